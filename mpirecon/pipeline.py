"""The SPMD run: the only module that sequences collective calls.

    rank 0: store attributes -> grid of chunks -> cost-balanced assignment, one Poisson
            lattice and support radius -> scatter
    every rank: for each chunk it owns, read core+overlap from the store and mesh it
    all: agree on failures -> seam polylines to rank 0, which plans the seam strips
         -> stream the chunk meshes (and the strips) to rank 0's PLY -> report

Every collective below is reached by every rank of ``comm`` on every path: errors found on one
rank are agreed on (collective.raise_if_any / on_root) before the next collective.
"""

from __future__ import annotations

import logging
import os
import time
import traceback

import numpy as np

from .chunk import ChunkResult, lattice_cell, mesh_chunk
from .collective import on_root, raise_if_any
from .config import ReconstructionConfig
from .errors import ChunkError, InputError
from .gather import check_writable, write_merged_ply
from .grid import assign_chunks, grid_lines, make_grid
from .report import build_report, peak_rss_bytes, write_report
from .stitch import stitch_grid
from . import store as point_store
from .store import StoreReader, read_cell_offsets, read_meta, row_ranges, sample_spacing_xy

log = logging.getLogger(__name__)
_warned_no_mpi_h5py = False


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity: a rank bound to one core gets 1)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS
        return os.cpu_count() or 1


def threads_per_rank(comm, requested: int | None) -> int:
    """Threads each rank gives Open3D and the kNN search: the user's number, or the node's
    cores divided among the ranks of ``comm`` on this node (so ranks x threads <= cores),
    and never more than the cores this rank is bound to. Collective."""
    from mpi4py import MPI

    node = comm.Split_type(MPI.COMM_TYPE_SHARED)  # called on every rank, even when unused
    try:
        ranks_here = node.Get_size()
    finally:
        node.Free()
    if requested is not None:
        return requested
    return max(1, min(usable_cores(), (os.cpu_count() or 1) // ranks_here))


def _plan(meta, config: ReconstructionConfig, n_ranks: int):
    """Rank 0: the chunks, and per rank the list of chunks it owns (cost = points under it)."""
    chunks = make_grid(meta.bbox_xy, config.grid[0], config.grid[1], config.overlap)
    owners = assign_chunks(chunk_point_counts(meta, chunks), n_ranks)
    per_rank = [[c for c, o in zip(chunks, owners) if o == r] for r in range(n_ranks)]
    # one Poisson lattice for all chunks: --resolution, or --depth for the largest chunk
    z_range = meta.bbox[5] - meta.bbox[2]
    extent = max(max(c.padded.width, c.padded.height, z_range) for c in chunks)
    cell = lattice_cell(extent, config)
    origin = (meta.bbox[0], meta.bbox[1], meta.bbox[2])
    # one support radius for all chunks, so that neighbours trim alike at their seam
    support = config.poisson.support_radius
    if support is None:
        spacing = sample_spacing_xy(meta)
        support = config.poisson.support_spacings * spacing if spacing > 0 else 2.0 * cell
    return per_rank, owners, cell, origin, support


def _warn_once_without_mpi_h5py(rank: int) -> None:
    global _warned_no_mpi_h5py
    if rank == 0 and not point_store.mpio_available() and not _warned_no_mpi_h5py:
        _warned_no_mpi_h5py = True
        log.warning("h5py was built without MPI: every rank opens the store read-only on its "
                    "own (correct, but without MPI-IO); see README to build parallel h5py")


def reconstruct(store: str, output: str, config: ReconstructionConfig, comm,
                report_path: str | None = None) -> dict:
    """Mesh ``store`` into ``output`` (binary PLY) on every rank of ``comm``; return the report
    on every rank. Raises the same MpireconError on every rank when the run fails."""
    config.validate()
    comm = comm.Dup()  # library traffic stays off the caller's communicator
    try:
        return _reconstruct(store, output, config, comm, report_path)
    finally:
        comm.Free()


def _reconstruct(store, output, config, comm, report_path):
    t0 = time.perf_counter()
    rank, size = comm.Get_rank(), comm.Get_size()

    def check_inputs():
        meta = read_meta(store)
        check_writable(output)
        if report_path:
            check_writable(report_path)
        return meta

    meta = on_root(comm, check_inputs)
    threads = threads_per_rank(comm, config.threads)
    plan = on_root(comm, lambda: _plan(meta, config, size), broadcast=False)
    my_chunks = comm.scatter(plan[0] if rank == 0 else None, root=0)
    cell, origin, support = comm.bcast(plan[2:] if rank == 0 else None, root=0)
    resolved = {"cell": cell, "lattice_origin": list(origin), "support_radius": support,
                "threads_per_rank": threads}
    if rank == 0:
        log.info("%d points, grid %dx%d, %d chunks on %d ranks, %d threads per rank, "
                 "Poisson cell %.4g (%s), support radius %.3g", meta.point_count, *config.grid,
                 len(plan[1]), size, threads, cell, config.poisson.effective_depth_rule, support)

    _warn_once_without_mpi_h5py(rank)
    results: list[ChunkResult] = []
    error = None
    bytes_read = 0
    reader = StoreReader(meta, comm)  # collective open (MPI-IO) when h5py has MPI
    try:
        for chunk in my_chunks:
            try:
                cloud = reader.read_box(chunk.padded)
                results.append(mesh_chunk(chunk, cloud, config, threads=threads,
                                          rgb_max=meta.rgb_max, cell=cell,
                                          lattice_origin=origin, support_radius=support))
                del cloud
            except Exception as exc:  # noqa: BLE001 - agreed on below, on every rank
                log.error("chunk %d failed: %s\n%s", chunk.id, exc, traceback.format_exc())
                error = ChunkError(f"chunk {chunk.id} (core box {chunk.core.as_list()}) failed "
                                   f"on rank {rank}: {exc}")
                break
        bytes_read = reader.bytes_read
    finally:
        reader.close()  # collective close: reached on every rank, failed or not
    raise_if_any(comm, error)

    summaries = comm.gather([r.summary(rank) for r in results], root=0)
    borders = comm.gather([(r.chunk.id, r.seams, r.corners) for r in results], root=0)
    seam_rows: list = []

    def plan_seams(borders=borders):
        if config.merge != "zip":
            return []
        strips, rows = close_seams(borders, config, cell, meta.bbox_xy)
        seam_rows.extend(rows)
        return strips

    strips = on_root(comm, plan_seams, broadcast=False)
    del borders
    local = {r.chunk.id: r.mesh for r in results}
    with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
    n_vertices, n_triangles = write_merged_ply(
        comm, output, local, with_colours, extra_faces=strips,
        comments=[f"mpirecon {config.method} grid {config.grid[0]}x{config.grid[1]} "
                  f"merge {config.merge}",
                  f"crs_wkt_head {meta.crs[:60].replace(chr(10), ' ')}"])
    del local, strips

    seconds = time.perf_counter() - t0
    rank_info = {"rank": rank, "peak_rss_bytes": peak_rss_bytes(), "seconds": round(seconds, 3),
                 "threads": threads, "chunks": [r.chunk.id for r in results],
                 "bytes_read": int(bytes_read),
                 "busy_seconds": round(sum(r.seconds for r in results), 3)}
    ranks = comm.gather(rank_info, root=0)

    def finish():
        report = build_report(store=store, output=output, config=config.as_dict(),
                              chunks=[c for part in summaries for c in part], ranks=ranks,
                              mesh_vertices=n_vertices, mesh_triangles=n_triangles,
                              seconds=time.perf_counter() - t0, n_ranks=size, store_meta=meta,
                              seams=seam_rows, resolved=resolved)
        if report_path:
            try:
                write_report(report_path, report)
            except OSError as exc:
                os.remove(output)  # a mesh without its report would look like a complete run
                raise InputError(f"{report_path}: cannot write the report: {exc}") from exc
        t = report["totals"]
        log.info("wrote %s: %d vertices, %d triangles from %d chunks (%d empty) in %.1f s",
                 output, t["vertices"], t["triangles"], t["chunks"], t["chunks_empty"],
                 t["seconds"])
        return report

    return on_root(comm, finish)


def close_seams(borders, config, cell: float, bbox_xy):
    """Rank 0: strip triangles for every interior seam, from the gathered seam polylines."""
    nx, ny = config.grid
    curves = {cid: seams for part in borders for cid, seams, _ in part}
    corners: dict = {}
    for part in borders:
        for _, _, chunk_corners in part:
            for key, vertices in chunk_corners.items():
                corners.setdefault(key, set()).update(vertices)
    tolerance = config.seam_tolerance or 4.0 * cell
    strips, rows = stitch_grid(curves, corners, nx, ny, tolerance,
                               grid_lines(bbox_xy, nx, ny))
    for row in rows:
        row["tolerance"] = tolerance
    return strips, rows


def chunk_point_counts(meta, chunks) -> np.ndarray:
    """Points under each chunk's padded box, from the cell index alone (no point is read)."""
    offsets = read_cell_offsets(meta)
    return np.array([sum(b - a for a, b in row_ranges(c.padded, meta, offsets))
                     for c in chunks], dtype=np.int64)
