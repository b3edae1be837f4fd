"""Stage 1 by one distributed screened Poisson solve (``--solver distributed``).

Open3D's Poisson solves each chunk on its own, and two independent solves disagree near their
seam by about a cell wherever one looks (docs/seams.md). Here all ranks solve one Poisson
problem together, with Kazhdan and Hoppe's distributed solver (PoissonReconServer on rank 0,
one PoissonReconClient per rank; slabs along the data's longer side (slabs.slab_axis) kept
consistent by the solver itself):

    every rank: its chunks' points (core boxes only, so each point once) with normals
                estimated over the padded box (read and oriented by run/solve_stage.py,
                as every solve prepares a chunk) -> one points file (MPI-IO, chunk after chunk
                in id order, whichever rank holds them) in a temporary directory that all
                ranks see
    rank 0: the server; every rank: one client that solves its share of the slabs, one
                after the other -> one mesh file per slab (its shared boundary vertices
                listed, so the slabs make one mesh)
    every rank: each chunk's surface is the part of that mesh in the chunk's padded box, read
                from the slab files that reach it only, with the densities, the support trim
                and the colours of its points

Stage 2 (cut.finish_shared) trims with the one density threshold like any chunk, then keeps
the triangles whose centroid lies in the core box, whole; the vertices two chunks share are the
one mesh's own, and the merge makes them one vertex again (merge/weld.shared_vertex_reps).
The processes are watched in processes.py, the slabs counted in slabs.py, the cut in cut.py.

The number of slabs comes from the problem, not from the ranks: the plan takes the surface's
cells and the memory a slab may take (--solver-slab-memory), or --solver-slabs, and the
partition depth that gives the solver enough partitions to balance them (slabs.slab_layout).
The points file does not depend on which rank holds which chunk either, so the solve is the
same on any number of ranks, and with one thread per rank (the solver's serial mode) so is the
mesh, to the byte.

The solver's cube is the run's lattice cube (two anchor points at its corners, --scale 1), so
its finest cells are those that Open3D's chunks use. Its positions are float32 relative to
that cube's corner (about a millimetre 10 km from it). A failed or lost client loses the
whole solve: the run fails on every rank (no per-chunk failure, resume or chunk jobs).
"""

from __future__ import annotations

import logging
import os
import shutil
import time

import numpy as np

from ..atomic import temporary_dir
from ..context import RunContext
from ..errors import ConfigError, InputError, SolveFailed
from ..parallel import stopping
from ..parallel.collective import raise_if_any
from ..parallel.progress import Progress
from ..store.format import read_cell_offsets, run_cell_counts
from ..surface.chunk import ChunkResult
from ..surface.engine import EXTRA, open3d_installed, open3d_problem, refuse_without_open3d
from ..surface.lattice import Lattice
from .cut import cut_surfaces
from .processes import disk_note, solve
from .programs import POINT_DTYPE, POINT_FIELDS, find_programs, points_header
from .slabmesh import read_slab_header, slab_path
from .slabs import (
    anchor_records,
    partition_files,
    point_offsets,
    slab_axis,
    slab_extents,
    solver_lattice,
)
from .weights import balance_weights, partition_surface_cells, write_weights

log = logging.getLogger(__name__)


WRITE_PIECE = 1 << 28  # bytes per MPI-IO write: no 2 GiB count limit


def choose_solver(comm, config, per_chunk_only: str | None):
    """Collective. What ``--solver auto`` (the default) means for this run: the distributed
    solve (seamless, docs/seams.md) where it can run, else Open3D's solves chunk by chunk:
    when the run keeps chunks one by one (``per_chunk_only`` says why: a work directory, chunk
    jobs) or the solver's programs are not found on every rank. Returns (the configuration
    with the solver named, what the report says: asked, used, why, and whether a failed
    distributed solve falls back to the chunk-by-chunk one: only where Open3D is installed on
    every rank). Other methods: unchanged, None. A run that needs Open3D where it does not
    import on every rank is refused here, on every rank, before any work (engine.py)."""
    import dataclasses

    from mpi4py import MPI

    asked = config.poisson.solver
    if config.method != "poisson":
        _require_open3d(comm, f"--method {config.method}")
        return config, None
    used, why = asked, "asked for"
    if asked == "auto":
        say = log.info
        if per_chunk_only:
            used, why = "open3d", per_chunk_only
        elif comm.allreduce(_programs_found(), op=MPI.LAND):
            used, why = "distributed", "one solve over all chunks: seamless"
        else:
            used, why = "open3d", ("PoissonRecon's programs are not built with mpirecon's "
                                   "patches on every rank (scripts/build_poissonrecon.sh): "
                                   "the seams are not seamless")
            say = log.warning
        if used == "open3d":
            _require_open3d(comm, f"--solver auto ({why})", poisson=True)
        if comm.Get_rank() == 0:
            say("--solver auto: %s (%s)", used, why)
    elif used == "open3d":
        _require_open3d(comm, "--solver open3d", poisson=True)
    falls_back = (asked == "auto" and used == "distributed"
                  and comm.allreduce(open3d_installed(poisson=True), op=MPI.LAND))
    if asked == "auto" and used == "distributed" and not falls_back and comm.Get_rank() == 0:
        log.info("Open3D 0.20 or newer is not installed on every rank: a failed distributed "
                 "solve fails the run (with it, %s, the chunks would be solved one by one "
                 "instead)", EXTRA)
    choice = {"asked": asked, "used": used, "why": why, "falls_back": falls_back}
    return dataclasses.replace(config, poisson=dataclasses.replace(config.poisson,
                                                                   solver=used)), choice


def _require_open3d(comm, needed_by: str, poisson: bool = False) -> None:
    """Collective: Open3D imported on every rank (with ``poisson``: a release whose Poisson
    takes mpirecon's parameters), or the same refusal raised on every rank, naming
    ``needed_by`` and the first rank's reason."""
    problems = comm.allgather(open3d_problem(poisson))
    problem = next((p for p in problems if p is not None), None)
    if problem is not None:
        raise refuse_without_open3d(needed_by, problem)


def _programs_found() -> bool:
    try:
        find_programs()
        return True
    except ConfigError:
        return False


def solver_programs(comm) -> tuple[str, str]:
    """Collective: the server's and the client's paths, or the same error on every rank."""
    programs, error = None, None
    try:
        programs = find_programs()
    except Exception as exc:  # noqa: BLE001 - agreed on below
        error = exc
    raise_if_any(comm, error)
    return programs


def distributed_surfaces(ctx: RunContext, programs, reader, records: dict, empty: list,
                         merged: dict, my_chunks, scratch: str, wait=None,
                         started: float | None = None):
    """Collective. This rank's chunks after stage 1 from its oriented points (``records``:
    {chunk id: solver records relative to the cube's corner}, each chunk's core points once;
    ``empty``: the chunks too sparse to mesh; ``merged``: {chunk id: duplicates left out}):
    (empty results, surfaces). ``reader`` reads each chunk's points again for its cut's
    colours and support trim; ``scratch``: where the solve's temporary directory goes (every
    rank must see it); the solve's figures go to the run's record (ctx.record); ``wait``:
    what each surface becomes until the density threshold is agreed (cut.cut_surfaces);
    ``started``: when the read of the points began (the report's seconds_points count from
    there). Raises the same error on every rank when any part fails."""
    comm, config = ctx.comm, ctx.config
    started = time.perf_counter() if started is None else started
    lattice = cube_of(ctx)
    work = _shared_temp_dir(comm, scratch)
    try:
        points = os.path.join(work, "points.ply")
        axis = slab_axis(ctx.meta.bbox, config.poisson.slab_axis)
        with ctx.timeline.stage("points file"):
            total = _write_points(comm, points, records, lattice, axis)
        records.clear()  # the points are in the file
        slabs, depth = ctx.geometry.solve_layout
        points_seconds = time.perf_counter() - started
        done = {r.chunk.id for r in empty}
        todo = [c for c in my_chunks if c.id not in done]
        if total == 0:  # nothing anywhere: every chunk is empty, no solve
            return empty, []
        out = os.path.join(work, "mesh.ply")
        weights, weights_path = _balance_weights(ctx, lattice, depth, axis, work)
        solve_start = time.perf_counter()
        with ctx.timeline.stage("solve"):
            run = solve(comm, programs, points, out, work, lattice, config, ctx.threads, slabs,
                        depth, ctx.timeline, axis, weights_path)
        solve_seconds = time.perf_counter() - solve_start
        ranges = slab_extents(run.slab_ranges, lattice, depth, axis)
        if len(ranges) != slabs:  # the same log on every rank: every rank raises
            raise SolveFailed(f"the Poisson server's log names {len(ranges)} slab ranges, not "
                              f"{slabs}")
        solve_notes = _solve_figures(comm, run, total, lattice, slabs, depth, ranges,
                                     points_seconds, solve_seconds, axis)
        solve_notes["slab_balance_weights"] = [int(weights[a:b].sum())
                                               for a, b in run.slab_ranges]
        ctx.record.distributed_solve = solve_notes
        with ctx.timeline.stage("cut surfaces"):  # one span: the headers and the cut
            surfaces, error = _cut(ctx, out, slabs, ranges, axis, reader, my_chunks, empty,
                                   todo, lattice, merged, solve_notes, wait)
        raise_if_any(comm, error)
        # which slab files each rank read
        solve_notes["slabs_read_per_rank"] = comm.allgather(solve_notes.pop("slabs_read", []))
        chunk_results = empty + [s for s in surfaces if isinstance(s, ChunkResult)]
        return chunk_results, [s for s in surfaces if not isinstance(s, ChunkResult)]
    finally:
        # told to stop, no collective (the other ranks may be gone) and the files go at once
        if stopping.requested() is not None:
            shutil.rmtree(work, ignore_errors=True)
        else:
            comm.Barrier()  # nobody reads the solver's files any more
            if comm.Get_rank() == 0:
                shutil.rmtree(work, ignore_errors=True)


def _balance_weights(ctx: RunContext, lattice: Lattice, depth: int, axis: int, work: str):
    """Collective: each partition's load-balance weight (weights.py: its surface cells in
    points, from the store's cell index within the run's extent), on every rank, and on rank 0
    the file the server reads them from (None elsewhere)."""
    weights, path, error = None, None, None
    if ctx.comm.Get_rank() == 0:
        meta = ctx.meta
        try:
            weights = balance_weights(partition_surface_cells(
                run_cell_counts(meta, read_cell_offsets(meta)), meta.cell_origin,
                meta.cell_size, lattice, depth, axis, ctx.geometry.cell))
            path = os.path.join(work, "balance_weights.txt")
            write_weights(path, weights)
        except OSError as exc:  # every rank raises it below, none waits for rank 0
            error = SolveFailed(f"cannot write the load balance's weights in {work}: {exc}")
    raise_if_any(ctx.comm, error)
    return ctx.comm.bcast(weights, root=0), path


def cube_of(ctx: RunContext) -> Lattice:
    """The solver's cube: the run's lattice cube (its finest cells are those of Open3D's
    chunks)."""
    return solver_lattice(ctx.meta.bbox, ctx.geometry.cell, ctx.geometry.origin,
                          ctx.config.poisson.scale)


def _solve_figures(comm, run, total, lattice, slabs, depth, ranges, points_seconds,
                   solve_seconds, axis) -> dict:
    """The report's account of the solve (rank 0 logs its summary)."""
    if comm.Get_rank() == 0:
        log.info("distributed Poisson: %d points, depth %d, %d slabs over 2^%d partitions "
                 "(%s per rank), solved in %.1f s; largest client %.0f MB, server %.0f MB",
                 total, lattice.depth, slabs, depth,
                 "/".join(str(k) for k in sorted(set(run.slabs_per_rank))), solve_seconds,
                 max(run.client_peaks) / 1e6, run.server_peak / 1e6)
    return {"points": total, "depth": lattice.depth, "cube_corner": list(lattice.corner),
            "cube_side": lattice.side, "slabs": slabs, "partition_depth": depth,
            "partition_files": partition_files(slabs, depth),
            "slab_axis": "xy"[axis],
            "slab_boundaries": [round(b, 4) for _, b in ranges[:-1]],
            "seconds_points": round(points_seconds, 3), "seconds_solve": round(solve_seconds, 3),
            "solver_peak_rss_bytes": int(max(run.client_peaks + [run.server_peak])),
            **run.as_dict()}


def _cut(ctx, out, slabs, ranges, axis, reader, my_chunks, empty, todo, lattice, merged,
         solve_notes, wait):
    """Collective: the slab files' headers, then this rank's chunks cut from them, with the
    progress of all chunks (the empty ones count as done); (surfaces, this rank's error or
    None: the caller agrees on it)."""
    comm = ctx.comm
    slab_files = _slab_headers(comm, out, slabs)
    surfaces, error = [], None
    progress = Progress(comm, comm.allreduce(len(my_chunks)))
    for _ in empty:
        progress.chunk_done(0)
    try:
        surfaces = cut_surfaces(ctx, slab_files, ranges, axis, reader, todo, lattice,
                                progress, merged, solve_notes, wait)
    except Exception as exc:  # noqa: BLE001 - agreed on by the caller
        error = exc
    finally:
        progress.finish()  # every rank, before the next collective
    return surfaces, error


def _slab_headers(comm, out: str, slabs: int):
    """Collective: the headers of the solver's slab files, read once on rank 0 (a few KB
    each) and sent to every rank; the same error on every rank when one is not right."""
    files, error = None, None
    if comm.Get_rank() == 0:
        try:
            files = [read_slab_header(slab_path(out, i)) for i in range(slabs)]
        except InputError as exc:
            error = SolveFailed(f"the distributed Poisson solve's mesh: {exc}")
    files, error = comm.bcast((files, error), root=0)
    if error is not None:
        raise error
    return files


def _shared_temp_dir(comm, scratch: str) -> str:
    """Collective: a new directory under ``scratch`` (which every rank must see), made by
    rank 0; checked to be visible on every rank."""
    made, error = None, None
    if comm.Get_rank() == 0:
        try:
            made = temporary_dir("solve", scratch)
        except OSError as exc:
            error = SolveFailed(f"{scratch}: cannot make the distributed solve's temporary "
                               f"directory there: {exc}")
    made, error = comm.bcast((made, error), root=0)
    if error is not None:
        raise error
    seen = None if os.path.isdir(made) else SolveFailed(
        f"{made}: the distributed solve's temporary directory is not visible on this rank; "
        "give --solver-dir a directory that all nodes share")
    try:
        raise_if_any(comm, seen)
    except SolveFailed:
        if comm.Get_rank() == 0:
            shutil.rmtree(made, ignore_errors=True)
        raise
    return made


def _along(coordinate: np.ndarray) -> np.ndarray:
    """The order of a chunk's records along the slabs' axis, in 65,536 bins of its extent
    there (a radix sort), ties in the order they came: a few ms a million records."""
    if len(coordinate) == 0:
        return np.zeros(0, np.int64)
    values = coordinate.astype(np.float64)
    low, span = float(values.min()), float(values.max() - values.min())
    scaled = (values - low) * (65535.0 / span if span > 0 else 0.0)
    return np.argsort(np.clip(scaled, 0, 65535).astype(np.uint16), kind="stable")


def _write_points(comm, path: str, records: dict, lattice: Lattice, axis: int) -> int:
    """Collective: every rank's records into one PLY, the anchors then each chunk's in id
    order (point_offsets), each chunk's sorted along the slabs' ``axis``, by MPI-IO. Returns
    the number of data points. The solver hands each slab's connection an even share of the
    file to partition: sorted, a share falls in a narrow band of its chunk, and its
    connection makes files for the few partitions there (patch level 5), not for all of
    them. The order depends on the chunks alone: the same file on any number of ranks."""
    from mpi4py import MPI

    counts = {}
    for part in comm.allgather({cid: len(r) for cid, r in records.items()}):
        counts.update(part)
    offsets = point_offsets(counts)
    total = sum(counts.values())
    header = points_header(total + 2)
    size = POINT_DTYPE.itemsize
    pieces = [(offsets[cid], r) for cid, r in records.items()]
    if comm.Get_rank() == 0:
        pieces.insert(0, (0, anchor_records(lattice)))
    error = None
    fh = MPI.File.Open(comm, path, MPI.MODE_WRONLY | MPI.MODE_CREATE)

    def write_at(offset: int, data: np.ndarray) -> None:
        status = MPI.Status()  # a full disk can give a short write and no error
        fh.Write_at(offset, data, status)
        if status.Get_count(MPI.BYTE) != len(data):
            raise OSError(f"wrote {status.Get_count(MPI.BYTE)} of {len(data)} bytes at "
                          f"offset {offset}{disk_note(path)}")

    try:
        if comm.Get_rank() == 0:
            write_at(0, np.frombuffer(header, np.uint8))
        for first, part in pieces:
            if first > 0:  # a chunk's records (the anchors come first, at 0)
                part = part[_along(part[POINT_FIELDS[axis]])]
            raw = np.ascontiguousarray(part).view(np.uint8).reshape(-1)
            offset = len(header) + first * size
            for start in range(0, len(raw), WRITE_PIECE):
                write_at(offset + start, raw[start:start + WRITE_PIECE])
    except Exception as exc:  # noqa: BLE001 - agreed on below
        error = SolveFailed(f"{path}: cannot write the points for the distributed solve: {exc}")
    finally:
        fh.Close()  # collective
    raise_if_any(comm, error)
    return total


