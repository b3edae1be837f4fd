"""The SPMD run: the only module that sequences collective calls.

    rank 0: store attributes -> the plan (plan.py: grid of chunks, predicted costs, the
            cost-balanced assignment, refusal of a plan that does not fit the memory, one
            Poisson lattice and support radius) -> scatter
    every rank: for each chunk it owns, read core+overlap from the store and compute its
            surface (stage 1; kept in / taken from the work directory when there is one)
    all: one density threshold -> trim and clip every chunk (stage 2) -> agree on failures
         -> seam polylines to rank 0, which plans the seam strips
         -> stream the chunk meshes (and the strips) to rank 0's PLY, each made into its
            final part when its turn comes (with a work directory the finished meshes wait
            on disk until then: held.py) -> report
    An independent chunk job (--chunks) stops after stage 1; ``merge`` takes every chunk's
    stage 1 from the work directory and does the rest.

Every collective below is reached by every rank of ``comm`` on every path: errors found on one
rank are agreed on (collective.raise_if_any / on_root) before the next collective.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
import traceback
from dataclasses import dataclass

import numpy as np

from ..config import ReconstructionConfig
from ..errors import ChunkError, ConfigError, InputError, MpireconError, SolveFailed
from ..geometry.borders import seam_vertex_mask
from ..geometry.grid import interior_seams
from ..geometry.mesh import Mesh, loaded
from ..merge.layout import finalize_part, global_indices
from ..merge.plan import plan_merge
from ..merge.quality import part_quality
from ..output.atomic import check_directory
from ..output.formats import output_format
from ..output.mesh_h5 import write_merged_h5
from ..output.ply import write_merged_ply
from ..output.report import build_report, peak_rss_bytes, write_report
from ..output.tiles import prepare_tile_dir, write_tile_index, write_tiles
from ..parallel.collective import allreduce_quantile, on_root, raise_if_any
from ..parallel.node import node_memory_per_rank, ranks_on_this_node, threads_per_rank
from ..parallel.progress import Progress
from ..planning.plan import make_plan, warn_if_finer_than_the_data
from ..poissonrecon.cut import finish_shared
from ..poissonrecon.solve import choose_solver, distributed_surfaces
from ..store.filters import clip_extent, read_chunk
from ..store.format import mpio_available, read_meta
from ..store.reader import StoreReader
from ..surface.chunk import ChunkResult, ChunkSurface, finish_chunk, surface_chunk
from ..surface.coverage import COVERAGE_CELLS, PROBES, weighted_sums
from .chunklog import chunk_log
from .faults import inject as inject_fault
from .held import LazyParts, let_go
from .timelimit import run_with_time_limit
from .workdir import KeptSurface, WorkDir, config_hash, keep_mesh

log = logging.getLogger(__name__)
_warned_no_mpi_h5py = False


def _check_workdir(workdir: WorkDir, store, config, meta, merge_only: bool) -> str:
    """Rank 0: the work directory's configuration hash, after checking that it was made by
    this configuration on this store (merge: that the store has not changed since)."""
    if not merge_only:
        return workdir.prepare(store, config, meta)
    digest = workdir.read_run()["hash"]
    if config_hash(config, meta) != digest:
        raise InputError(f"{store} is not the store that {workdir.path} was made from (or it "
                         "has changed since): its points, extent or attributes differ")
    return digest


def _chunk_job_report(comm, got, store, config, meta, resolved, report_path, workdir, t0):
    """Collective: the report of an independent chunk job (no mesh: the merge makes it)."""
    rank = comm.Get_rank()
    summaries = comm.gather([g.summary(rank) for g in got], root=0)
    ranks = comm.gather({"rank": rank, "peak_rss_bytes": peak_rss_bytes(),
                         "chunks": [g.chunk.id for g in got],
                         "busy_seconds": round(sum(g.seconds for g in got), 3)}, root=0)

    def finish():
        report = build_report(store=store, output=None, config=config.as_dict(),
                              chunks=[c for part in summaries for c in part], ranks=ranks,
                              mesh_vertices=0, mesh_triangles=0,
                              seconds=time.perf_counter() - t0, n_ranks=comm.Get_size(),
                              store_meta=meta, resolved=resolved)
        report["workdir"] = os.path.abspath(workdir.path)
        if report_path:
            try:
                write_report(report_path, report)
            except OSError as exc:
                raise InputError(f"{report_path}: cannot write the report: {exc}") from exc
        t = report["totals"]
        log.info("kept %d chunks in %s (%d done, %d empty, %d failed) in %.1f s; merge them "
                 "with 'mpirecon merge %s -o MESH'", t["chunks"], workdir.path, t["chunks_done"],
                 t["chunks_empty"], t["chunks_failed"], t["seconds"], workdir.path)
        return report

    return on_root(comm, finish)


@dataclass
class ChunkFiles:
    """Where a run keeps and finds its chunks: the work directory (with the configuration's
    hash), whether finished chunks are taken from it (resume, merge) and whether only taken
    (merge: nothing is computed), the per-chunk log directory; for a distributed solve the
    directory that all ranks see for its files, whether a failed distributed solve falls back
    to the chunk-by-chunk one (--solver auto), and what the solve reports."""

    workdir: WorkDir | None = None
    digest: str = ""
    reuse: bool = False
    load_only: bool = False
    log_dir: str | None = None
    scratch: str = "."
    falls_back: bool = False
    notes: dict = dataclasses.field(default_factory=dict)


def _fall_back(comm, notes: dict, exc: Exception) -> None:
    """--solver auto: the distributed solve failed (on every rank), so the chunks are solved
    one by one instead; said in the log and in the report (resolved.solver)."""
    reason = str(exc).splitlines()[0][:500] if str(exc) else type(exc).__name__
    notes["solver"] = dict(notes.get("solver") or {}, used="open3d", fell_back_because=reason)
    notes.pop("distributed_solve", None)
    if comm.Get_rank() == 0:
        log.warning("the distributed solve failed (%s); solving the chunks one by one "
                    "instead (seams as --solver open3d)", reason)


def _mesh_chunks(comm, meta, my_chunks, config, threads, cell, origin, support, spacing,
                 duplicates, store_corner, files: ChunkFiles, stage_one_only=False, t0=None):
    """Collective. This rank's chunks, read and meshed in two stages with one density threshold
    agreed between them; a chunk that fails is kept as "failed" (or, with on_chunk_error
    "fail", the run fails on every rank). Stage 1 is taken from the work directory where it is
    kept there, and kept there when computed. Returns (results, bytes read, threshold); with
    ``stage_one_only`` the stage-1 outcomes and no threshold. ``t0``: the run's start, from
    which each chunk's start is timed (the report's timeline)."""
    t0 = time.perf_counter() if t0 is None else t0
    if config.poisson.solver == "distributed":  # validate(): poisson only
        try:
            results, surfaces, bytes_read = distributed_surfaces(
                comm, meta, my_chunks, config, threads, cell, origin, support, duplicates,
                store_corner, files.scratch, files.notes, t0)
        except SolveFailed as exc:  # raised on every rank alike; the data's errors are not
            if not files.falls_back:
                raise
            _fall_back(comm, files.notes, exc)
            results, surfaces, bytes_read = _surfaces_chunk_by_chunk(
                comm, meta, my_chunks, config, threads, cell, origin, support, spacing,
                duplicates, store_corner, files, t0)
    else:
        results, surfaces, bytes_read = _surfaces_chunk_by_chunk(
            comm, meta, my_chunks, config, threads, cell, origin, support, spacing,
            duplicates, store_corner, files, t0)
    rank = comm.Get_rank()
    with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
    spill = files.workdir is not None
    error = None
    if stage_one_only:
        return sorted(results + surfaces, key=lambda r: r.chunk.id), bytes_read, None

    # one density threshold for all chunks, so neighbours trim alike at their seams
    threshold = allreduce_quantile(comm, [_counted_densities(s) for s in surfaces
                                          if s.densities is not None],
                                   config.poisson.density_quantile)
    try:
        while surfaces:
            surface = surfaces.pop(0)
            try:
                if isinstance(surface, KeptSurface):  # back from the work directory
                    kept, surface = surface, files.workdir.load(surface.chunk, files.digest,
                                                                with_colours)
                    surface.started, surface.reused = kept.started, kept.reused
                finish = finish_shared if surface.ids is not None else finish_chunk
                result = finish(surface, config, threshold)
                if spill and result.mesh.n_triangles:  # waits on disk for the write
                    result.mesh = keep_mesh(result.mesh, files.workdir.merge_dir,
                                            result.chunk.id)
                results.append(result)
            except Exception as exc:  # noqa: BLE001 - agreed on below, on every rank
                error = _chunk_error(surface.chunk, rank, exc)
                if config.on_chunk_error == "fail":
                    break
                results.append(_failed(surface.chunk, exc, meta, surface))
                results[-1].started = surface.started
                error = None
            del surface
    finally:
        surfaces.clear()
    try:
        raise_if_any(comm, error)
    except MpireconError:
        for r in results:  # the finished meshes kept for the write that will not come
            let_go(r.mesh)
        raise
    results.sort(key=lambda r: r.chunk.id)
    return results, bytes_read, threshold


def _counted_densities(surface) -> np.ndarray:
    """The densities that count towards the agreed threshold: all of a chunk's own solve (or
    of one kept in the work directory), those in the core box of a cut of the shared mesh."""
    counted = getattr(surface, "counted", None)
    return surface.densities if counted is None else surface.densities[counted]


def _surfaces_chunk_by_chunk(comm, meta, my_chunks, config, threads, cell, origin, support,
                             spacing, duplicates, store_corner, files: ChunkFiles, t0):
    """Collective. Stage 1 chunk by chunk, each surface solved on its own points (Open3D's
    Poisson, ball pivoting or alpha shapes): (results, surfaces, bytes read)."""
    rank = comm.Get_rank()
    with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
    # with a work directory the surfaces wait there between the stages (KeptSurface)
    spill = files.workdir is not None
    results: list[ChunkResult] = []
    surfaces: list[ChunkSurface | KeptSurface] = []
    error = None
    bytes_read = 0
    progress = Progress(comm, comm.allreduce(len(my_chunks)))
    reader = StoreReader(meta, comm)  # collective open (MPI-IO) when h5py has MPI
    try:
        for chunk in my_chunks:
            got = None
            started = time.perf_counter() - t0
            if files.reuse:
                try:
                    got = files.workdir.load(chunk, files.digest, with_colours,
                                             densities_only=spill)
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
                    cloud = read_chunk(reader, chunk, config.filters, store_corner)

                    def work(chunk=chunk, cloud=cloud):
                        inject_fault(chunk.id)
                        return surface_chunk(chunk, cloud, config, threads=threads,
                                             rgb_max=meta.rgb_max, cell=cell,
                                             lattice_origin=origin, support_radius=support,
                                             spacing=spacing, duplicate_tolerance=duplicates)

                    got = run_with_time_limit(work, config.chunk_timeout, f"chunk {chunk.id}",
                                              scratch=files.workdir.chunk_dir
                                              if files.workdir else None)
                    points = len(cloud)
                    got.started = started
                    del cloud, work
                    if files.workdir is not None:
                        files.workdir.save(got, files.digest, rank)
                        if isinstance(got, ChunkSurface):
                            got = KeptSurface.of(got)  # the mesh is let go: it is on disk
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
    with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
    reason = str(exc) if isinstance(exc, MpireconError) else f"{type(exc).__name__}: {exc}"
    return ChunkResult(chunk, Mesh.empty(with_colours), "failed",
                       surface.points if surface else 0, surface.points_read if surface else 0,
                       surface.seconds if surface else 0.0, message=reason)


def _warn_once_without_mpi_h5py(rank: int) -> None:
    global _warned_no_mpi_h5py
    if rank == 0 and not mpio_available() and not _warned_no_mpi_h5py:
        _warned_no_mpi_h5py = True
        log.warning("h5py was built without MPI: every rank opens the store read-only on its "
                    "own (correct, but without MPI-IO); see README to build parallel h5py")


def reconstruct(store: str, output: str | None, config: ReconstructionConfig, comm,
                report_path: str | None = None, tiles: str | None = None, *,
                workdir: str | None = None, resume: bool = False,
                chunks: list[int] | None = None, log_dir: str | None = None,
                solver_dir: str | None = None) -> dict:
    """Mesh ``store`` into ``output`` (binary PLY, or HDF5 for .h5) on every rank of ``comm``,
    and with ``tiles`` one PLY per chunk into that directory; return the report on every rank.
    Raises the same MpireconError on every rank when the run fails.

    ``workdir`` keeps every chunk's surface and status there (``log_dir`` defaults to its
    logs/); ``resume`` takes the chunks already finished there with the same configuration;
    ``chunks`` (ids) processes only those into ``workdir``, without ``output``: an independent
    chunk job, merged later by ``merge``. ``solver_dir``: with ``--solver distributed``, where
    the solve's temporary files go (a directory every rank sees; default: the output's)."""
    config.validate()
    if config.poisson.solver == "distributed" and (workdir or resume or chunks is not None):
        raise ConfigError("--solver distributed solves all chunks at once: --workdir, "
                          "--resume and --chunks are not available with it")
    if chunks is not None:
        if workdir is None:
            raise ConfigError("--chunks needs --workdir: the chunks are kept there for "
                              "'mpirecon merge'")
        if output is not None or tiles is not None:
            raise ConfigError("--chunks writes only into --workdir; write the mesh with "
                              "'mpirecon merge WORKDIR -o MESH'")
    elif output is None:
        raise ConfigError("an output mesh (-o) is needed, unless --chunks is given")
    else:
        output_format(output)
    if resume and workdir is None:
        raise ConfigError("--resume needs --workdir (where the finished chunks are kept)")
    comm = comm.Dup()  # library traffic stays off the caller's communicator
    try:
        config, solver = choose_solver(comm, config, _chunk_by_chunk_only(workdir, chunks))
        return _reconstruct(store, output, config, comm, report_path, tiles,
                            _RunFiles(workdir, resume, chunks, log_dir, merge_only=False,
                                      solver_dir=solver_dir or os.path.dirname(
                                          os.path.abspath(output or ".")), solver=solver))
    finally:
        comm.Free()


def _chunk_by_chunk_only(workdir, chunks) -> str | None:
    """Why this run must solve its chunks one by one (--solver auto then means open3d)."""
    if chunks is not None:
        return "--chunks: a chunk job solves its chunks alone"
    if workdir is not None:
        return "--workdir keeps and resumes chunks solved one by one"
    return None


def merge(workdir: str, output: str, comm, report_path: str | None = None,
          tiles: str | None = None, threads: int | None = None,
          min_coverage: float | None = None) -> dict:
    """Merge the chunks kept in ``workdir`` (by runs with --chunks or --workdir) into
    ``output``, seamlessly, with the configuration they were made with; chunks that are not
    done there are reported failed and the output marked incomplete. Collective."""
    output_format(output)
    comm = comm.Dup()
    try:
        store, config = on_root(comm, lambda: WorkDir(workdir).run_config()[:2])
        if threads is not None:
            config = dataclasses.replace(config, threads=threads)
        if min_coverage is not None:
            config = dataclasses.replace(config, min_coverage=min_coverage).validate()
        return _reconstruct(store, output, config, comm, report_path, tiles,
                            _RunFiles(workdir, True, None, None, merge_only=True))
    finally:
        comm.Free()


@dataclass
class _RunFiles:
    """What reconstruct and merge were asked about the work directory."""

    workdir: str | None
    resume: bool
    chunks: list[int] | None
    log_dir: str | None
    merge_only: bool
    solver_dir: str = "."
    solver: dict | None = None  # choose_solver's account, for the report


def _reconstruct(store, output, config, comm, report_path, tiles, run: _RunFiles):
    t0 = time.perf_counter()
    rank, size = comm.Get_rank(), comm.Get_size()
    workdir = WorkDir(run.workdir) if run.workdir else None
    log_dir = run.log_dir or (workdir.log_dir if workdir else None)

    def check_inputs():
        meta = read_meta(store)
        for path in (output, report_path):
            if path:
                check_directory(path)
        if tiles:
            prepare_tile_dir(tiles)
        digest = ""
        if workdir is not None:
            digest = _check_workdir(workdir, store, config, meta, run.merge_only)
        if log_dir and not run.merge_only:
            try:
                os.makedirs(log_dir, exist_ok=True)
            except OSError as exc:
                raise InputError(f"{log_dir}: cannot create the log directory: {exc}") from None
        return meta, digest

    meta, digest = on_root(comm, check_inputs)
    files = ChunkFiles(workdir, digest, reuse=run.resume, load_only=run.merge_only,
                       log_dir=None if run.merge_only else log_dir, scratch=run.solver_dir,
                       falls_back=bool(run.solver and run.solver["falls_back"]))
    if run.solver is not None:
        files.notes["solver"] = {k: v for k, v in run.solver.items() if k != "falls_back"}
    store_corner = meta.bbox[:3]  # decimation voxels are anchored here, whatever the --bbox
    if config.filters.bbox is not None:  # the run's extent: the store's, narrowed
        x0, y0, x1, y1 = clip_extent(meta.bbox_xy, config.filters)
        meta = dataclasses.replace(meta, bbox=(x0, y0, meta.bbox[2], x1, y1, meta.bbox[5]))
    ranks_here = ranks_on_this_node(comm)
    threads = threads_per_rank(config.threads, ranks_here)
    memory_limit = (config.max_memory_per_rank if config.max_memory_per_rank is not None
                    else node_memory_per_rank(ranks_here))

    def planned():  # rank 0: refused from the cell index, before any point is read
        plan = make_plan(meta, config, size, run.chunks, force=config.force,
                         memory_limit=None if run.merge_only else memory_limit,
                         kept=workdir is not None)
        warn_if_finer_than_the_data(plan, config.method)
        return plan

    plan = on_root(comm, planned, broadcast=False)
    my_chunks = comm.scatter(plan.per_rank() if rank == 0 else None, root=0)
    cell, origin, support, spacing, spacing_xy, duplicates, lines = comm.bcast(
        (plan.cell, plan.origin, plan.support, plan.spacing, plan.spacing_xy, plan.duplicates,
         plan.lines) if rank == 0 else None, root=0)
    resolved = {"cell": cell, "lattice_origin": list(origin), "support_radius": support,
                "point_spacing": spacing, "point_spacing_xy": spacing_xy,
                "duplicate_tolerance": duplicates, "threads_per_rank": threads,
                "extent_xy": list(meta.bbox_xy),
                "grid_lines": {"x": np.asarray(lines[0], float).tolist(),
                               "y": np.asarray(lines[1], float).tolist()},
                "memory_per_rank": memory_limit
                if np.isfinite(memory_limit) else None}
    if rank == 0:  # what the cost model predicted, beside what each chunk then measured
        resolved["predicted"] = {c.id: cost.as_dict() for c, cost in zip(plan.chunks,
                                                                           plan.costs)}
        resolved["predicted_rank_peaks"] = [round(p) for p in plan.rank_peaks]
    if rank == 0:
        log.info("%d points, grid %dx%d, %d chunks on %d ranks, %d threads per rank, %s, "
                 "cell %.4g (%s), point spacing %.3g (x-y), support radius %.3g, duplicate "
                 "tolerance %.3g", meta.point_count, *config.grid, len(plan.chunks), size,
                 threads, config.method, cell,
                 config.poisson.effective_depth_rule if config.method == "poisson"
                 else "point spacing", spacing_xy, support, duplicates)

    if run.chunks is not None:  # an independent chunk job: stage 1 into the work directory
        got, _, _ = _mesh_chunks(comm, meta, my_chunks, config, threads, cell, origin,
                                 support, spacing, duplicates, store_corner, files,
                                 stage_one_only=True, t0=t0)
        return _chunk_job_report(comm, got, store, config, meta, resolved, report_path,
                                 workdir, t0)

    _warn_once_without_mpi_h5py(rank)
    results, bytes_read, threshold = _mesh_chunks(comm, meta, my_chunks, config, threads, cell,
                                                  origin, support, spacing, duplicates,
                                                  store_corner, files, t0=t0)
    resolved["density_threshold"] = threshold if np.isfinite(threshold) else None
    resolved.update(files.notes)
    peak_before_merge = peak_rss_bytes()  # the surfaces' stages; the write comes next

    mine = [r.summary(rank) for r in results]
    coverage = _run_coverage(comm, mine, config.min_coverage)
    try:  # with a work directory the finished meshes wait in W/merge until written
        summaries = comm.gather(mine, root=0)
        borders = comm.gather([(r.chunk.id, r.seams, r.corners, r.folds, r.shared)
                               for r in results], root=0)
        sizes = comm.gather({r.chunk.id: (r.mesh.n_vertices, r.mesh.n_triangles)
                             for r in results}, root=0)
        merge = on_root(comm, lambda b=borders: plan_merge(b, sizes, config, cell, lines),
                        broadcast=False)
        del borders
        my_plans = comm.scatter([{cid: merge.layout.parts[cid] for cid in part}
                                 for part in sizes] if rank == 0 else None, root=0)
        with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
        failed = sorted(c for part in comm.allgather([r.chunk.id for r in results
                                                      if r.status == "failed"]) for c in part)
        comments = [f"mpirecon {config.method} grid {config.grid[0]}x{config.grid[1]} "
                    f"merge {config.merge}",
                    f"crs_wkt_head {meta.crs[:60].replace(chr(10), ' ')}"]
        if failed:  # the mesh is written, but must not look complete
            comments.insert(0, f"mpirecon INCOMPLETE: chunks {' '.join(map(str, failed))} "
                               "failed (see the report)")
        if coverage["too_low"]:
            comments.insert(0, f"mpirecon INCOMPLETE: {_coverage_words(coverage)}")
        tile_rows = None
        if tiles:
            tile_rows = write_tiles(comm, tiles, {r.chunk.id: r.mesh for r in results},
                                    {r.chunk.id: r.chunk for r in results}, comments)
        parts, pieces = _final_parts(results, my_plans, config, lines)
        if output_format(output) == "h5":
            write_merged_h5(comm, output, parts, merge.layout if rank == 0 else None,
                            with_colours,
                            {"crs": meta.crs, "grid": f"{config.grid[0]}x{config.grid[1]}",
                             "merge": config.merge, "method": config.method,
                             "failed_chunks": np.array(failed, dtype=np.int64),
                             "coverage": np.nan if coverage["fraction"] is None
                             else coverage["fraction"],
                             "coverage_too_low": coverage["too_low"]})
        else:
            write_merged_ply(comm, output, parts, merge.layout if rank == 0 else None,
                             with_colours, comments=comments)
    finally:  # what a failed write did not take
        for r in results:
            let_go(r.mesh)
        if workdir is not None:
            workdir.remove_merge_dir()
    quality = _merged_quality(comm, pieces, merge, lines)
    del parts, pieces
    n_vertices = n_triangles = 0
    if rank == 0:
        n_vertices, n_triangles = merge.layout.vertices, merge.layout.faces
        seam_rows = merge.rows
        merge = None

    seconds = time.perf_counter() - t0
    rank_info = {"rank": rank, "peak_rss_bytes": peak_rss_bytes(),
                 "peak_rss_before_merge_bytes": peak_before_merge, "seconds": round(seconds, 3),
                 "threads": threads, "chunks": [r.chunk.id for r in results],
                 "bytes_read": int(bytes_read),
                 "busy_seconds": round(sum(r.seconds for r in results), 3)}
    ranks = comm.gather(rank_info, root=0)

    def finish():
        report = build_report(store=store, output=output, config=config.as_dict(),
                              chunks=[c for part in summaries for c in part], ranks=ranks,
                              mesh_vertices=n_vertices, mesh_triangles=n_triangles,
                              seconds=time.perf_counter() - t0, n_ranks=size, store_meta=meta,
                              seams=seam_rows, resolved=resolved, quality=quality,
                              coverage=coverage)
        if report_path:
            try:
                write_report(report_path, report)
            except OSError as exc:
                os.remove(output)  # a mesh without its report would look like a complete run
                raise InputError(f"{report_path}: cannot write the report: {exc}") from exc
        if tiles:  # the index last: without it, the tiles are those of an unfinished run
            try:
                write_tile_index(tiles, tile_rows)
            except InputError:
                os.remove(output)
                raise
        t = report["totals"]
        log.info("wrote %s: %d vertices, %d triangles from %d chunks (%d empty) in %.1f s",
                 output, t["vertices"], t["triangles"], t["chunks"], t["chunks_empty"],
                 t["seconds"])
        for c in report["chunks"]:
            if c["status"] == "failed":
                log.error("chunk %d (core box %s) could not be meshed: %s", c["id"], c["core"],
                          c["message"])
        _log_coverage(report["chunks"], coverage)
        zipped = all("open_border_edges" in row for row in seam_rows)  # else: one solve, cut
        on_planes = (f", {sum(r['open_border_edges'] + r['open_strip_edges'] for r in seam_rows)}"
                     " of them on the seam planes" if zipped else "")
        log.info("mesh quality: %d open edges (%d within 0.5 of a seam line%s), %d non-manifold "
                 "edges, %d connected components, %d seam vertices welded; largest seam gap "
                 "before closing %.3g", quality["open_edges"], quality["open_edges_near_seams"],
                 on_planes, quality["non_manifold_edges"], quality["components"],
                 quality["welded_vertices"],
                 max([row["largest_gap"] for row in seam_rows], default=0.0))
        return report

    return on_root(comm, finish)


def _run_coverage(comm, summaries, minimum: float) -> dict:
    """Collective: how much of the run's input its mesh covers (coverage.py), on every rank
    (the outputs of a run that covers too little are marked incomplete)."""
    covered, points = comm.allreduce(np.array(weighted_sums(summaries)))
    fraction = float(covered / points) if points > 0 else None
    return {"fraction": None if fraction is None else round(fraction, 4),
            "points": int(points), "probes_per_chunk": PROBES, "radius_cells": COVERAGE_CELLS,
            "min_coverage": minimum,
            "too_low": fraction is not None and fraction < minimum}


def _coverage_words(coverage: dict) -> str:
    return (f"the mesh covers {100 * coverage['fraction']:.1f}% of the input points (less "
            f"than --min-coverage {coverage['min_coverage']:g})")


def _log_coverage(chunks, coverage: dict) -> None:
    """Rank 0: the run's coverage, loudly when too low (with the chunks that cover least)."""
    if coverage["fraction"] is None:
        return
    if not coverage["too_low"]:
        log.info("the mesh covers %.1f%% of the input points (within %g cells of a vertex)",
                 100 * coverage["fraction"], coverage["radius_cells"])
        return
    worst = sorted((c for c in chunks if c.get("coverage") is not None and c["points"]),
                   key=lambda c: c["coverage"])[:3]
    log.error("%s: nearly nothing of the input was meshed. The support trim or the density "
              "trim may have removed the surface (resolved.support_radius, --support-radius, "
              "--trim-quantile). Chunks covering least: %s. Give --min-coverage 0 if this is "
              "expected", _coverage_words(coverage),
              ", ".join(f"{c['id']} ({100 * c['coverage']:.1f}% of {c['points']} points)"
                        for c in worst) or "none measured")


def _final_parts(results, my_plans, config, lines) -> tuple[LazyParts, list[dict]]:
    """This rank's chunks as final parts (welded vertices removed, global vertex numbers),
    made one at a time as the writer takes them, and the list that receives each one's share
    of the merged mesh's figures as it is made."""
    seams = interior_seams(lines)
    pieces: list[dict] = []

    def make(r):
        mesh, plan = loaded(r.mesh), my_plans[r.chunk.id]
        if r.shared is None:
            on_seam = seam_vertex_mask(mesh, r.chunk, *config.grid)
        else:  # cut from one shared mesh: the vertices other chunks may hold too
            on_seam = np.zeros(mesh.n_vertices, dtype=bool)
            on_seam[r.shared[0]] = True
        index = global_indices(mesh.n_vertices, plan)
        pieces.append(part_quality(mesh, on_seam, index, r.chunk.id, seams))
        return finalize_part(mesh, plan)

    return LazyParts(results, make), pieces


def _merged_quality(comm, pieces, merge, lines):
    """Collective: the merged mesh's figures on rank 0 (None elsewhere)."""
    pieces = comm.gather(pieces, root=0)
    return on_root(comm, lambda p=pieces: merge.quality(p, interior_seams(lines)),
                   broadcast=False)


