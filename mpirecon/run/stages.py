"""This rank's chunks through their two stages, on every rank together: stage 1 (a chunk's
surface: by the one distributed solve, or each chunk by its own solve; taken from or kept in
the work directory when there is one), one density threshold agreed over every chunk, then
stage 2 (trimmed and clipped). A chunk that fails is kept as "failed" (or, with
--on-chunk-error fail, the run fails on every rank); every collective is reached by every rank
on every path.
"""

from __future__ import annotations

import logging
import shutil
import time
import traceback
from dataclasses import dataclass

from ..atomic import temporary_dir
from ..context import RunContext, RunRecord
from ..errors import ChunkError, InputError, MpireconError, SolveFailed
from ..geometry.mesh import Mesh
from ..parallel.collective import allreduce_quantile, raise_if_any
from ..parallel.progress import Progress
from ..poissonrecon.cut import finish_shared
from ..store.filters import read_chunk
from ..store.reader import StoreReader
from ..surface.chunk import ChunkResult, ChunkSurface, finish_chunk, surface_chunk
from ..surface.classes import vertex_classes
from .chunklog import chunk_log
from .faults import inject as inject_fault
from .held import let_go
from .solve_stage import solved_surfaces
from .timelimit import run_with_time_limit
from .waiting import WaitingSurface, keeper_for
from .workdir import WorkDir, keep_mesh

log = logging.getLogger(__name__)


@dataclass
class ChunkFiles:
    """Where a run keeps and finds its chunks: the work directory (with the configuration's
    hash), whether finished chunks are taken from it (resume, merge) and whether only taken
    (merge: nothing is computed), the per-chunk log directory; for a distributed solve the
    directory that all ranks see for its files, whether a failed distributed solve falls back
    to the chunk-by-chunk one (--solver auto)."""

    workdir: WorkDir | None = None
    digest: str = ""
    reuse: bool = False
    load_only: bool = False
    log_dir: str | None = None
    scratch: str = "."
    falls_back: bool = False
    held_dir: str | None = None  # this rank's waiting cuts and finished meshes (no W)

    def remove_held(self) -> None:
        """The rank's held surfaces' and meshes' directory, gone (the write took them, or
        will not come)."""
        if self.held_dir is not None:
            shutil.rmtree(self.held_dir, ignore_errors=True)
            self.held_dir = None


def _fall_back(comm, record: RunRecord, exc: Exception) -> None:
    """--solver auto: the distributed solve failed (on every rank), so the chunks are solved
    one by one instead; said in the log and in the report (resolved.solver)."""
    reason = str(exc).splitlines()[0][:500] if str(exc) else type(exc).__name__
    record.solver = dict(record.solver or {}, used="open3d", fell_back_because=reason)
    record.distributed_solve = record.surfaces_wait = None
    if comm.Get_rank() == 0:
        log.warning("the distributed solve failed (%s); solving the chunks one by one "
                    "instead (seams as --solver open3d)", reason)


def mesh_chunks(ctx: RunContext, my_chunks, files: ChunkFiles, stage_one_only: bool = False):
    """Collective. This rank's chunks, read and meshed in two stages with one density threshold
    agreed between them; a chunk that fails is kept as "failed" (or, with on_chunk_error
    "fail", the run fails on every rank). Stage 1 is taken from the work directory where it is
    kept there, and kept there when computed. Returns (results, bytes read, threshold); with
    ``stage_one_only`` the stage-1 outcomes and no threshold."""
    comm, config = ctx.comm, ctx.config
    results, surfaces, bytes_read, spill_to, keeper = _stage_one(ctx, my_chunks, files)
    if stage_one_only:
        return sorted(results + surfaces, key=lambda r: r.chunk.id), bytes_read, None

    # one density threshold for all chunks, so neighbours trim alike at their seams
    with ctx.timeline.stage("density threshold"):
        threshold = allreduce_quantile(comm, [s.counted for s in surfaces
                                              if s.counted is not None],
                                       config.poisson.density_quantile)
    # the points again, for each finished mesh's vertex classes (collective open and close)
    classes_from = StoreReader(ctx.meta, comm) if ctx.meta.has_classes else None
    try:
        error = _stage_two(ctx, surfaces, results, threshold, spill_to, keeper.back_stage,
                           classes_from)
    finally:
        surfaces.clear()
        if classes_from is not None:
            classes_from.close()
    try:
        raise_if_any(comm, error)
    except MpireconError:
        for r in results:  # the finished meshes kept for the write that will not come
            let_go(r.mesh)
        files.remove_held()
        raise
    results.sort(key=lambda r: r.chunk.id)
    return results, bytes_read, threshold


def _stage_one(ctx: RunContext, my_chunks, files: ChunkFiles):
    """Collective: this rank's stage-1 outcomes (results of empty or failed chunks, surfaces
    waiting for the threshold), the bytes it read, where the finished meshes wait (a
    directory, or None: in memory) and where the surfaces wait (waiting.keeper_for). The
    distributed solve where asked, falling back to chunk by chunk where it fails and may;
    chunk by chunk otherwise."""
    config = ctx.config
    spill_to = files.workdir.merge_dir if files.workdir is not None else None
    if config.poisson.solver != "distributed":  # validate(): poisson only
        return _chunk_by_chunk(ctx, my_chunks, files, spill_to)
    if spill_to is None:
        # without a work directory the cuts and then the finished meshes wait on disk,
        # beside the solver's files: held in memory they would add up to the rank's whole
        # share of the mesh (the cuts until the threshold, the meshes until the write)
        try:
            files.held_dir = temporary_dir("held", files.scratch)
        except OSError as exc:  # this rank's surfaces and meshes wait in memory instead
            log.warning("rank %d: surfaces and finished meshes wait in memory (%s: %s)",
                        ctx.rank, files.scratch, exc)
    keeper = keeper_for(None, files.digest, ctx.meta.has_colours, files.held_dir)
    ctx.record.surfaces_wait = keeper.where
    try:
        results, surfaces, bytes_read = solved_surfaces(ctx, my_chunks, files.scratch,
                                                        keeper.keep)
    except SolveFailed as exc:  # raised on every rank alike; the data's errors are not
        if not files.falls_back:
            raise
        files.remove_held()  # chunk by chunk without W: the finished meshes in memory
        _fall_back(ctx.comm, ctx.record, exc)
        return _chunk_by_chunk(ctx, my_chunks, files, spill_to)
    if spill_to is None:
        spill_to = files.held_dir
        ctx.record.finished_meshes_wait = "on disk" if spill_to else "in memory"
    return results, surfaces, bytes_read, spill_to, keeper


def _chunk_by_chunk(ctx: RunContext, my_chunks, files: ChunkFiles, spill_to):
    """Stage 1 chunk by chunk, the surfaces waiting in the work directory where there is
    one, else in memory: _stage_one's five."""
    keeper = keeper_for(files.workdir, files.digest, ctx.meta.has_colours, None)
    return (*_surfaces_chunk_by_chunk(ctx, my_chunks, files, keeper), spill_to, keeper)


def _stage_two(ctx: RunContext, surfaces: list[WaitingSurface], results: list,
               threshold: float, spill_to, back_stage: str | None, classes_from=None):
    """This rank's waiting surfaces trimmed at ``threshold`` and clipped, one at a time, into
    ``results`` (each surface let go once done; ``back_stage``: the timeline's name for
    bringing one back, None where it waited in memory), each mesh's vertices given the class
    of their nearest points where ``classes_from`` (a store reader) is given; the first
    chunk's error where the run must fail on it (on_chunk_error "fail"), else None (failed
    chunks are kept as results)."""
    config, meta = ctx.config, ctx.meta
    while surfaces:
        surface = surfaces.pop(0)
        try:
            if back_stage is None:
                surface = surface.take()
            else:
                with ctx.timeline.stage(back_stage):
                    surface = surface.take()
            finish = finish_shared if surface.ids is not None else finish_chunk
            with ctx.timeline.stage("trim and clip"):
                result = finish(surface, config, threshold)
            if classes_from is not None and result.mesh.n_vertices:
                with ctx.timeline.stage("vertex classes"):
                    cloud = read_chunk(classes_from, result.chunk, config.filters,
                                       ctx.geometry.store_corner)
                    result.mesh.classes = vertex_classes(result.mesh.vertices, cloud.xyz,
                                                         cloud.classification)
                    del cloud
            if spill_to and result.mesh.n_triangles:  # waits on disk for the write
                with ctx.timeline.stage("finished mesh to disk"):
                    result.mesh = keep_mesh(result.mesh, spill_to, result.chunk.id)
            results.append(result)
        except Exception as exc:  # noqa: BLE001 - agreed on by the caller, on every rank
            if config.on_chunk_error == "fail":
                return _chunk_error(surface.chunk, ctx.rank, exc)
            results.append(_failed(surface.chunk, exc, meta, surface))
            results[-1].started = surface.started
        del surface
    return None


def _surfaces_chunk_by_chunk(ctx: RunContext, my_chunks, files: ChunkFiles, keeper):
    """Collective. Stage 1 chunk by chunk, each surface solved on its own points (Open3D's
    Poisson, ball pivoting or alpha shapes) and kept waiting by ``keeper``: (results,
    surfaces, bytes read)."""
    comm, config, meta = ctx.comm, ctx.config, ctx.meta
    rank = comm.Get_rank()
    results: list[ChunkResult] = []
    surfaces: list[WaitingSurface] = []
    error = None
    bytes_read = 0
    progress = Progress(comm, comm.allreduce(len(my_chunks)))
    reader = StoreReader(meta, comm)  # collective open (MPI-IO) when h5py has MPI
    try:
        for chunk in my_chunks:
            got = None
            started = time.perf_counter() - ctx.started
            if files.reuse:
                try:
                    got = keeper.found(chunk)
                except InputError as exc:  # a damaged kept file: redo the chunk, on this rank
                    log.warning("chunk %d: %s; computing it again", chunk.id, exc)
                    got = None
                if got is not None:
                    got.reused = True
            if got is None and files.load_only:
                got = _failed(chunk, ChunkError(_not_kept(files.workdir, chunk.id)), meta)
            if got is not None:
                got.started = started
                (results if isinstance(got, ChunkResult) else surfaces).append(got)
                progress.chunk_done(got.points_read)
                continue
            with chunk_log(files.log_dir, chunk.id, rank):
                try:
                    with ctx.timeline.stage("read points"):
                        cloud = read_chunk(reader, chunk, config.filters,
                                           ctx.geometry.store_corner)
                    with ctx.timeline.stage("chunk surface (normals, solve)"):
                        got = run_with_time_limit(
                            _chunk_surface,
                            (chunk, cloud, config, ctx.threads, meta.rgb_max, ctx.geometry),
                            config.chunk_timeout, f"chunk {chunk.id}",
                            scratch=files.workdir.chunk_dir if files.workdir else None)
                    points = len(cloud)
                    got.started = started
                    del cloud
                    if files.workdir is not None:
                        with ctx.timeline.stage("surface to work dir"):
                            files.workdir.save(got, files.digest, rank)
                    if isinstance(got, ChunkSurface):
                        got = keeper.keep(got)  # in the work directory: the mesh let go
                    (results if isinstance(got, ChunkResult) else surfaces).append(got)
                    progress.chunk_done(points)
                except Exception as exc:  # noqa: BLE001 - agreed on below, on every rank
                    error = _chunk_error(chunk, rank, exc)
                    failed = _failed(chunk, exc, meta)
                    failed.started = started
                    if files.workdir is not None:
                        _keep_failure(files, failed, rank)
                    if config.on_chunk_error == "fail":
                        break
                    results.append(failed)
                    progress.chunk_done(0)
                    error = None
        bytes_read = reader.bytes_read
    finally:
        progress.finish()  # every rank: no progress message outlives this loop
        reader.close()  # collective close: reached on every rank, failed or not
    raise_if_any(comm, error)
    return results, surfaces, bytes_read


def _chunk_surface(chunk, cloud, config, threads, rgb_max, geometry):
    """One chunk's surface, in the rank or in a child process under --chunk-timeout (so a
    module-level function: it travels by name)."""
    inject_fault(chunk.id)
    return surface_chunk(chunk, cloud, config, threads=threads, rgb_max=rgb_max,
                         geometry=geometry)


def _keep_failure(files: ChunkFiles, failed: ChunkResult, rank: int) -> None:
    try:  # the failure is reported anyway; a full disk must not hide it
        files.workdir.save(failed, files.digest, rank)
    except OSError as exc:
        log.error("chunk %d: cannot record its failure in %s: %s", failed.chunk.id,
                  files.workdir.path, exc)


def _not_kept(workdir: WorkDir, chunk_id: int) -> str:
    status = workdir.status(chunk_id)
    if status is None:
        return f"chunk {chunk_id} is not in {workdir.path} (never run, or its job was killed)"
    return (f"chunk {chunk_id} {status.get('status')} in {workdir.path}: "
            f"{status.get('message', '')} (log: {workdir.chunk_log(chunk_id)})")


def _chunk_error(chunk, rank: int, exc: BaseException) -> ChunkError:
    if isinstance(exc, MpireconError) and not getattr(exc, "traceback_text", ""):
        log.error("chunk %d failed: %s", chunk.id, exc)  # a known data problem: says it all
    else:  # the child's traceback when the chunk ran under a time limit
        log.error("chunk %d failed: %s\n%s", chunk.id, exc,
                  getattr(exc, "traceback_text", "") or traceback.format_exc())
    return ChunkError(f"chunk {chunk.id} (core box {chunk.core.as_list()}) failed on rank "
                      f"{rank}: {exc}")


def _failed(chunk, exc: BaseException, meta, surface=None) -> ChunkResult:
    """A chunk that could not be meshed: empty, with the reason; the run goes on."""
    with_colours = meta.has_colours
    reason = str(exc) if isinstance(exc, MpireconError) else f"{type(exc).__name__}: {exc}"
    return ChunkResult(chunk, Mesh.empty(with_colours), "failed",
                       surface.points if surface else 0, surface.points_read if surface else 0,
                       surface.seconds if surface else 0.0, message=reason)
