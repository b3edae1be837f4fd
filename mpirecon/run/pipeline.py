"""The SPMD run, as the sequence of its stages over one run context; the one module that
sequences them.

    rank 0: the inputs checked -> the plan (planning/: grid of chunks, predicted costs, the
            cost-balanced assignment, refusal of a plan that does not fit the memory, one
            Poisson lattice and support radius) -> scattered, the run context on every rank
    every rank: its chunks through stage 1 (their surfaces: the one distributed solve, or
            each chunk's own; kept in / taken from the work directory when there is one),
            one density threshold, stage 2 (trimmed, clipped): stages.py
    all: the coverage agreed -> the merge plan on rank 0 and the merged mesh streamed into
         its file (write.py) -> the report (finish.py)
    An independent chunk job (--chunks) stops after stage 1; ``merge`` takes every chunk's
    stage 1 from the work directory and does the rest.

Every collective is reached by every rank of the communicator on every path: errors found on
one rank are agreed on (parallel/collective.py: raise_if_any, on_root) before the next one.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass

import numpy as np

from ..atomic import check_directory, remove_leftovers
from ..config import ReconstructionConfig, refusal
from ..context import RunContext, RunRecord
from ..errors import InputError
from ..geometry.run import RunGeometry
from ..output.outputs import Outputs
from ..output.tiles import prepare_tile_dir
from ..output.tiles3d import prepare_3dtiles_dir
from ..parallel.collective import on_root
from ..parallel.node import (
    node_memory_per_rank,
    peak_rss_bytes,
    ranks_on_this_node,
    threads_per_rank,
)
from ..parallel.timeline import Timeline
from ..planning.plan import make_plan, warn_if_finer_than_the_data
from ..poissonrecon.solve import choose_solver
from ..store.filters import clip_extent, without_z_outliers
from ..store.crs import given_vertical_datum
from ..store.format import mpio_available, read_meta
from ..store.reuse import StoreReady
from . import faults
from .finish import chunk_job_report, final_report, rank_rows, run_coverage
from .stages import ChunkFiles, mesh_chunks
from .workdir import WorkDir, config_hash
from .write import write_outputs

log = logging.getLogger(__name__)
_warned_no_mpi_h5py = False


def reconstruct(store: str, output: str | None, config: ReconstructionConfig, comm,
                report_path: str | None = None, tiles: str | None = None, *,
                workdir: str | None = None, resume: bool = False,
                chunks: list[int] | None = None, log_dir: str | None = None,
                solver_dir: str | None = None, origin=None, float32: bool = False,
                tiles3d: str | None = None, store_ready: StoreReady | None = None,
                vertical_datum: str | None = None) -> dict:
    """Mesh ``store`` into ``output`` (binary PLY; HDF5 for .h5, binary glTF for .glb, OBJ for
    .obj: by its extension) on every rank of ``comm``,
    and with ``tiles`` one PLY per chunk into that directory; return the report on every rank.
    Raises the same MpireconError on every rank when the run fails.

    ``workdir`` keeps every chunk's surface and status there (``log_dir`` defaults to its
    logs/); ``resume`` takes the chunks already finished there with the same configuration;
    ``chunks`` (ids) processes only those into ``workdir``, without ``output``: an independent
    chunk job, merged later by ``merge``. ``solver_dir``: with ``--solver distributed``, where
    the solve's temporary files go (a directory every rank sees; default: the output's).
    ``origin`` ("auto", "none", (x, y, z)) and ``float32``: the frame of the output's vertices
    (output/frame.py; .glb and .obj are always written less an origin). ``tiles3d``: also a
    3D Tiles tileset with levels of detail into that directory (output/tiles3d.py).
    ``store_ready`` (store/reuse.py): how ``store`` was just made from point files (its ingest
    then starts the run's clock and timeline) or found unchanged. ``vertical_datum``
    ("EPSG:5720", "ellipsoidal"): the heights' datum for the 3D Tiles, over the store's
    (output/heights.py)."""
    outputs = Outputs(output, report_path, tiles, tiles3d, origin, float32,
                      given_vertical_datum(vertical_datum))
    check_request(config, outputs, workdir=workdir, resume=resume, chunks=chunks)
    comm = comm.Dup()  # library traffic stays off the caller's communicator
    try:
        config, solver = choose_solver(comm, config, _chunk_by_chunk_only(workdir, chunks))
        return _run(comm, config, RunRequest(
            store, outputs, workdir, resume, chunks, log_dir, merge_only=False, solver=solver,
            solver_dir=solver_dir or os.path.dirname(os.path.abspath(output or ".")),
            store_ready=store_ready))
    finally:
        comm.Free()


def check_request(config: ReconstructionConfig, outputs: Outputs, *, workdir=None,
                  resume=False, chunks=None) -> None:
    """The refusals that need no file and no rank: reconstruct's flags that cannot go
    together (the command line checks them before it ingests point files, too)."""
    config.validate()
    if config.poisson.solver == "distributed" and (workdir or resume or chunks is not None):
        raise refusal("--solver distributed solves all chunks at once: --workdir, "
                      "--resume and --chunks are not available with it")
    if chunks is not None:
        if workdir is None:
            raise refusal("--chunks needs --workdir: the chunks are kept there for "
                          "'mpirecon merge'")
        if outputs.mesh is not None or outputs.tiles is not None or \
                outputs.tiles3d is not None:
            raise refusal("--chunks writes only into --workdir; write the mesh with "
                          "'mpirecon merge WORKDIR -o MESH'")
    elif outputs.mesh is None:
        raise refusal("an output mesh (-o) is needed, unless --chunks is given")
    outputs.check()
    if resume and workdir is None:
        raise refusal("--resume needs --workdir (where the finished chunks are kept)")


def _chunk_by_chunk_only(workdir, chunks) -> str | None:
    """Why this run must solve its chunks one by one (--solver auto then means open3d)."""
    if chunks is not None:
        return "--chunks: a chunk job solves its chunks alone"
    if workdir is not None:
        return "--workdir keeps and resumes chunks solved one by one"
    return None


def merge(workdir: str, output: str, comm, report_path: str | None = None,
          tiles: str | None = None, threads: int | None = None,
          min_coverage: float | None = None, origin=None, float32: bool = False,
          tiles3d: str | None = None, vertical_datum: str | None = None) -> dict:
    """Merge the chunks kept in ``workdir`` (by runs with --chunks or --workdir) into
    ``output``, seamlessly, with the configuration they were made with; chunks that are not
    done there are reported failed and the output marked incomplete. Collective. ``origin``,
    ``float32`` and ``vertical_datum``: as for reconstruct."""
    outputs = Outputs(output, report_path, tiles, tiles3d, origin, float32,
                      given_vertical_datum(vertical_datum))
    outputs.check()
    comm = comm.Dup()
    try:
        store, config = on_root(comm, lambda: WorkDir(workdir).run_config()[:2])
        if threads is not None:
            config = dataclasses.replace(config, threads=threads)
        if min_coverage is not None:
            config = dataclasses.replace(config, min_coverage=min_coverage).validate()
        return _run(comm, config, RunRequest(store, outputs, workdir, resume=True, chunks=None,
                                             log_dir=None, merge_only=True))
    finally:
        comm.Free()


@dataclass
class RunRequest:
    """What reconstruct and merge were asked to do, with what files."""

    store: str
    outputs: Outputs
    workdir: str | None
    resume: bool
    chunks: list[int] | None
    log_dir: str | None
    merge_only: bool
    solver_dir: str = "."
    solver: dict | None = None  # choose_solver's account, for the report
    store_ready: StoreReady | None = None  # ingested just now from point files, or reused


def _run(comm, config, request: RunRequest) -> dict:
    """Collective: the run, stage by stage; the report on every rank. A store ingested just
    before (from the point files given) starts the run's clock: its wall time and timeline
    are the whole job's."""
    ready = request.store_ready
    started = ready.started if ready is not None else time.perf_counter()
    record = RunRecord()
    record.fault_injection = None if request.merge_only else faults.announce(comm)
    meta, files = _checked_inputs(comm, config, request, record)
    ctx, my_chunks = _planned(comm, config, meta, request, started, record)
    if request.chunks is not None:  # an independent chunk job: stage 1 into the work dir
        got, _, _ = mesh_chunks(ctx, my_chunks, files, stage_one_only=True)
        return chunk_job_report(ctx, got, request.store, request.outputs.report,
                                files.workdir)
    _warn_once_without_mpi_h5py(ctx.rank)
    try:
        results, bytes_read, threshold = mesh_chunks(ctx, my_chunks, files)
        record.density_threshold = threshold if np.isfinite(threshold) else None
        peak_before_merge = peak_rss_bytes()  # the surfaces' stages; the write comes next
        summaries = [r.summary(ctx.rank) for r in results]
        coverage = run_coverage(comm, summaries, config.min_coverage)
        written = write_outputs(ctx, results, request.outputs, coverage, files.workdir)
    finally:
        files.remove_held()  # the finished meshes that waited on disk: written, or not to be
    ranks = rank_rows(ctx, results, bytes_read, peak_before_merge)
    return final_report(ctx, request.store, request.outputs, comm.gather(summaries, root=0),
                        ranks, coverage, written)


def _checked_inputs(comm, config, request: RunRequest, record: RunRecord):
    """Collective: the store's metadata and where the run keeps and finds its chunks, once
    rank 0 has checked every input and output before any work; what --solver resolved to in
    ``record``."""
    workdir = WorkDir(request.workdir) if request.workdir else None
    log_dir = request.log_dir or (workdir.log_dir if workdir else None)

    def check():
        meta = read_meta(request.store)
        outputs = request.outputs
        for path in (outputs.mesh, outputs.report):
            if path:
                check_directory(path)
        if outputs.tiles:
            prepare_tile_dir(outputs.tiles)
        if outputs.tiles3d:
            prepare_3dtiles_dir(outputs.tiles3d, meta.crs)
        digest = ""
        if workdir is not None:
            digest = _check_workdir(workdir, request.store, config, meta, request.merge_only)
        if log_dir and not request.merge_only:
            try:
                os.makedirs(log_dir, exist_ok=True)
            except OSError as exc:
                raise InputError(f"{log_dir}: cannot create the log directory: {exc}") from None
        return meta, digest

    meta, digest = on_root(comm, check)
    _remove_leftovers(comm, [*request.outputs.written_beside, request.solver_dir,
                             workdir and workdir.path, workdir and workdir.chunk_dir,
                             workdir and workdir.merge_dir])
    files = ChunkFiles(workdir, digest, reuse=request.resume, load_only=request.merge_only,
                       log_dir=None if request.merge_only else log_dir,
                       scratch=request.solver_dir,
                       falls_back=bool(request.solver and request.solver["falls_back"]))
    if request.solver is not None:
        record.solver = {k: v for k, v in request.solver.items() if k != "falls_back"}
    return meta, files


def _planned(comm, config, meta, request: RunRequest, started: float, record: RunRecord):
    """Collective: rank 0's plan (refused, before any point is read, where it does not fit the
    memory), the run context every stage takes (with ``record``, which receives what the plan
    resolved) and this rank's chunks."""
    store_corner = meta.bbox[:3]  # decimation voxels are anchored here, whatever the --bbox
    whole = meta
    meta, filters = without_z_outliers(meta, config.filters)
    if filters is not config.filters:
        config = dataclasses.replace(config, filters=filters)
        if comm.Get_rank() == 0:
            log.warning("%d points isolated below z %.6g and %d above z %.6g (birds, "
                        "multipath, noise: found at ingest) are left out: the lattice spans "
                        "the surfaces' z range, not the store's %.6g to %.6g "
                        "(--keep-z-outliers keeps them)", meta.z_outliers[0], meta.bbox[2],
                        meta.z_outliers[1], meta.bbox[5], whole.bbox[2], whole.bbox[5])
    if config.filters.bbox is not None:  # the run's extent: the store's, narrowed
        x0, y0, x1, y1 = clip_extent(meta.bbox_xy, config.filters)
        meta = dataclasses.replace(meta, bbox=(x0, y0, meta.bbox[2], x1, y1, meta.bbox[5]))
    ranks_here = ranks_on_this_node(comm)
    threads = threads_per_rank(config.threads, ranks_here)
    memory_limit = (config.max_memory_per_rank if config.max_memory_per_rank is not None
                    else node_memory_per_rank(ranks_here))

    def plan_it():
        plan = make_plan(meta, config, comm.Get_size(), request.chunks, force=config.force,
                         memory_limit=None if request.merge_only else memory_limit,
                         kept=request.workdir is not None)
        warn_if_finer_than_the_data(plan, config.method)
        return plan

    plan = on_root(comm, plan_it, broadcast=False)
    my_chunks = comm.scatter(plan.per_rank() if comm.Get_rank() == 0 else None, root=0)
    geometry = comm.bcast(RunGeometry(plan.cell, plan.origin, plan.support, plan.spacing,
                                      plan.spacing_xy, plan.duplicates, plan.lines,
                                      tuple(store_corner), plan.solve_layout)
                          if comm.Get_rank() == 0 else None, root=0)
    ctx = RunContext(comm, meta, config, threads, geometry, started, Timeline(started), record)
    planned_from = 0.0
    ready = request.store_ready
    if ready is not None and not ready.reused:  # the ingest is the job's first stage
        planned_from = ready.ended - started
        ctx.timeline.add("ingest", 0.0, planned_from)
    ctx.timeline.add("inputs and plan", planned_from, ctx.timeline.now())
    record.geometry, record.threads_per_rank = geometry, threads
    record.extent_xy = list(meta.bbox_xy)
    record.memory_per_rank = memory_limit if np.isfinite(memory_limit) else None
    if ready is not None:
        record.store = ready.record()
    if ctx.rank == 0:  # what the cost model predicted, beside what each chunk then measured
        record.predicted = {c.id: cost.as_dict() for c, cost in zip(plan.chunks, plan.costs)}
        record.predicted_rank_peaks = [round(p) for p in plan.rank_peaks]
        record.predicted_solve = plan.solve  # the slabs, what each solver process should hold
        _log_plan(ctx, len(plan.chunks))
    return ctx, my_chunks


def _log_plan(ctx: RunContext, chunks: int) -> None:
    config, g = ctx.config, ctx.geometry
    log.info("%d points, grid %dx%d, %d chunks on %d ranks, %d threads per rank, %s, "
             "cell %.4g (%s), point spacing %.3g (x-y), support radius %.3g, duplicate "
             "tolerance %.3g", ctx.meta.point_count, *config.grid, chunks, ctx.size,
             ctx.threads, config.method, g.cell,
             config.poisson.effective_depth_rule if config.method == "poisson"
             else "point spacing", g.spacing_xy, g.support, g.duplicates)


def _remove_leftovers(comm, places) -> None:
    """What runs killed on this node left in the run's directories (their temporary files
    and directories, by name: atomic.remove_leftovers), removed by every rank for its node."""
    folders = {p if os.path.isdir(p) else os.path.dirname(os.path.abspath(p))
               for p in places if p}
    for folder in sorted(folders):
        removed = remove_leftovers(folder)
        if removed:
            log.warning("rank %d: removed what a killed run left in %s: %s", comm.Get_rank(),
                        folder, ", ".join(sorted(removed)))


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


def _warn_once_without_mpi_h5py(rank: int) -> None:
    global _warned_no_mpi_h5py
    if rank == 0 and not mpio_available() and not _warned_no_mpi_h5py:
        _warned_no_mpi_h5py = True
        log.warning("h5py was built without MPI: every rank opens the store read-only on its "
                    "own (correct, but without MPI-IO); see README to build parallel h5py")
