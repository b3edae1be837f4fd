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
import dataclasses
import traceback
from dataclasses import dataclass

import numpy as np

from .assemble import Layout, finalize_part, global_indices, plan_layout
from .chunk import (ChunkResult, ChunkSurface, finish_chunk, lattice_cell, seam_vertex_mask,
                    surface_chunk)
from .collective import allreduce_quantile, on_root, raise_if_any
from .config import ReconstructionConfig
from .errors import ChunkError, ConfigError, InputError, MpireconError
from .filters import apply_filters, clip_extent
from .gather import check_writable, write_merged_ply
from .grid import assign_chunks, grid_lines, make_grid
from .mesh import Mesh
from .mesh_h5 import write_merged_h5
from .progress import Progress
from .quality import merged_quality, part_quality, seam_lines
from .report import build_report, peak_rss_bytes, write_report
from .stitch import stitch_grid
from .tiles import prepare_tile_dir, write_tiles
from .weld import (WELD_FRACTION, apply_welds, border_edge_uses, plan_welds, seam_positions,
                   weld_candidates)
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
    spacing = None
    if config.method != "poisson":  # no lattice: seams and welds scale with the point spacing
        spacing = sample_spacing_xy(meta, dims=3)
        cell = spacing if spacing > 0 else cell
    origin = (meta.bbox[0], meta.bbox[1], meta.bbox[2])
    # one support radius for all chunks, so that neighbours trim alike at their seam
    support = config.poisson.support_radius
    spacing_xy = sample_spacing_xy(meta)
    if support is None:
        support = config.poisson.support_spacings * spacing_xy if spacing_xy > 0 else 2.0 * cell
    if config.method == "poisson":
        _warn_if_too_fine(cell, spacing_xy, chunks, n_ranks)
    return per_rank, owners, cell, origin, support, spacing


# A rough cost model, to warn before the work (the planning issue fits a real one): an aerial
# surface has about 2.2 triangles per finest cell of its x-y area, and Open3D's Poisson peaks at
# about 700 bytes per output triangle (both measured on the Montpellier example).
TRIANGLES_PER_CELL, BYTES_PER_TRIANGLE = 2.2, 700


def _warn_if_too_fine(cell: float, spacing_xy: float, chunks, n_ranks: int) -> None:
    largest = max(c.padded.width * c.padded.height for c in chunks)
    triangles = TRIANGLES_PER_CELL * largest / cell ** 2
    need = triangles * BYTES_PER_TRIANGLE
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / max(
            1, min(n_ranks, os.cpu_count() or 1))
    except (ValueError, OSError, AttributeError):
        have = float("inf")
    if (spacing_xy > 0 and cell < 0.5 * spacing_xy) or need > 0.8 * have:
        log.warning("Poisson cell %.3g is finer than half the median point spacing %.3g or "
                    "than the memory allows: the largest chunk would make about %.3g triangles "
                    "and need about %.1f GB (%.1f GB per rank here); consider a coarser "
                    "--resolution or a finer --grid", cell, spacing_xy, triangles, need / 1e9,
                    have / 1e9)


def _mesh_chunks(comm, meta, my_chunks, config, threads, cell, origin, support, spacing,
                 store_corner):
    """Collective. This rank's chunks, read and meshed in two stages with one density threshold
    agreed between them; a chunk that fails is kept as "failed" (or, with on_chunk_error
    "fail", the run fails on every rank). Returns (results, bytes read, threshold)."""
    rank = comm.Get_rank()
    results: list[ChunkResult] = []
    surfaces: list[ChunkSurface] = []
    error = None
    bytes_read = 0
    progress = Progress(comm, config.grid[0] * config.grid[1])
    reader = StoreReader(meta, comm)  # collective open (MPI-IO) when h5py has MPI
    try:
        for chunk in my_chunks:
            try:
                cloud = apply_filters(reader.read_box(chunk.padded), config.filters,
                                      store_corner)
                got = surface_chunk(chunk, cloud, config, threads=threads,
                                    rgb_max=meta.rgb_max, cell=cell, lattice_origin=origin,
                                    support_radius=support, spacing=spacing)
                (results if isinstance(got, ChunkResult) else surfaces).append(got)
                progress.chunk_done(len(cloud))
                del cloud
            except Exception as exc:  # noqa: BLE001 - agreed on below, on every rank
                error = _chunk_error(chunk, rank, exc)
                if config.on_chunk_error == "fail":
                    break
                results.append(_failed(chunk, exc, meta))
                progress.chunk_done(0)
                error = None
        bytes_read = reader.bytes_read
    finally:
        progress.finish()  # every rank: no progress message outlives this loop
        reader.close()  # collective close: reached on every rank, failed or not
    raise_if_any(comm, error)

    # one density threshold for all chunks, so neighbours trim alike at their seams
    threshold = allreduce_quantile(comm, [s.densities for s in surfaces
                                          if s.densities is not None],
                                   config.poisson.density_quantile)
    try:
        while surfaces:
            surface = surfaces.pop(0)
            try:
                results.append(finish_chunk(surface, config, threshold))
            except Exception as exc:  # noqa: BLE001 - agreed on below, on every rank
                error = _chunk_error(surface.chunk, rank, exc)
                if config.on_chunk_error == "fail":
                    break
                results.append(_failed(surface.chunk, exc, meta, surface))
                error = None
            del surface
    finally:
        surfaces.clear()
    raise_if_any(comm, error)
    results.sort(key=lambda r: r.chunk.id)
    return results, bytes_read, threshold



def _chunk_error(chunk, rank: int, exc: BaseException) -> ChunkError:
    if isinstance(exc, MpireconError):  # a known data problem: its message says it all
        log.error("chunk %d failed: %s", chunk.id, exc)
    else:
        log.error("chunk %d failed: %s\n%s", chunk.id, exc, traceback.format_exc())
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
    if rank == 0 and not point_store.mpio_available() and not _warned_no_mpi_h5py:
        _warned_no_mpi_h5py = True
        log.warning("h5py was built without MPI: every rank opens the store read-only on its "
                    "own (correct, but without MPI-IO); see README to build parallel h5py")


def reconstruct(store: str, output: str, config: ReconstructionConfig, comm,
                report_path: str | None = None, tiles: str | None = None) -> dict:
    """Mesh ``store`` into ``output`` (binary PLY, or HDF5 for .h5) on every rank of ``comm``,
    and with ``tiles`` one PLY per chunk into that directory; return the report on every rank.
    Raises the same MpireconError on every rank when the run fails."""
    config.validate()
    output_format(output)
    comm = comm.Dup()  # library traffic stays off the caller's communicator
    try:
        return _reconstruct(store, output, config, comm, report_path, tiles)
    finally:
        comm.Free()


def _reconstruct(store, output, config, comm, report_path, tiles):
    t0 = time.perf_counter()
    rank, size = comm.Get_rank(), comm.Get_size()

    def check_inputs():
        meta = read_meta(store)
        check_writable(output)
        if report_path:
            check_writable(report_path)
        if tiles:
            prepare_tile_dir(tiles)
        return meta

    meta = on_root(comm, check_inputs)
    store_corner = meta.bbox[:3]  # decimation voxels are anchored here, whatever the --bbox
    if config.filters.bbox is not None:  # the run's extent: the store's, narrowed
        x0, y0, x1, y1 = clip_extent(meta.bbox_xy, config.filters)
        meta = dataclasses.replace(meta, bbox=(x0, y0, meta.bbox[2], x1, y1, meta.bbox[5]))
    threads = threads_per_rank(comm, config.threads)
    plan = on_root(comm, lambda: _plan(meta, config, size), broadcast=False)
    my_chunks = comm.scatter(plan[0] if rank == 0 else None, root=0)
    cell, origin, support, spacing = comm.bcast(plan[2:] if rank == 0 else None, root=0)
    resolved = {"cell": cell, "lattice_origin": list(origin), "support_radius": support,
                "point_spacing": spacing, "threads_per_rank": threads,
                "extent_xy": list(meta.bbox_xy)}
    if rank == 0:
        log.info("%d points, grid %dx%d, %d chunks on %d ranks, %d threads per rank, %s, "
                 "cell %.4g (%s), support radius %.3g", meta.point_count, *config.grid,
                 len(plan[1]), size, threads, config.method, cell,
                 config.poisson.effective_depth_rule if config.method == "poisson"
                 else "point spacing", support)

    _warn_once_without_mpi_h5py(rank)
    results, bytes_read, threshold = _mesh_chunks(comm, meta, my_chunks, config, threads, cell,
                                                  origin, support, spacing, store_corner)
    resolved["density_threshold"] = threshold if np.isfinite(threshold) else None

    summaries = comm.gather([r.summary(rank) for r in results], root=0)
    borders = comm.gather([(r.chunk.id, r.seams, r.corners) for r in results], root=0)
    sizes = comm.gather({r.chunk.id: (r.mesh.n_vertices, r.mesh.n_triangles) for r in results},
                        root=0)
    merge = on_root(comm, lambda b=borders: plan_merge(b, sizes, config, cell, meta.bbox_xy),
                    broadcast=False)
    del borders
    my_plans = comm.scatter([{cid: merge.layout.parts[cid] for cid in part} for part in sizes]
                            if rank == 0 else None, root=0)
    with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
    failed = sorted(c for part in comm.allgather([r.chunk.id for r in results
                                                  if r.status == "failed"]) for c in part)
    comments = [f"mpirecon {config.method} grid {config.grid[0]}x{config.grid[1]} "
                f"merge {config.merge}", f"crs_wkt_head {meta.crs[:60].replace(chr(10), ' ')}"]
    if failed:  # the mesh is written, but must not look complete
        comments.insert(0, f"mpirecon INCOMPLETE: chunks {' '.join(map(str, failed))} failed "
                           "(see the report)")
    if tiles:
        write_tiles(comm, tiles, {r.chunk.id: r.mesh for r in results},
                    {r.chunk.id: r.chunk for r in results}, comments)
    parts, quality = _final_parts(comm, results, my_plans, merge, config, meta.bbox_xy)
    if output_format(output) == "h5":
        write_merged_h5(comm, output, parts, merge.layout if rank == 0 else None, with_colours,
                        {"crs": meta.crs, "grid": f"{config.grid[0]}x{config.grid[1]}",
                         "merge": config.merge, "method": config.method,
                         "failed_chunks": np.array(failed, dtype=np.int64)})
    else:
        write_merged_ply(comm, output, parts, merge.layout if rank == 0 else None,
                         with_colours, comments=comments)
    del parts
    n_vertices = n_triangles = 0
    if rank == 0:
        n_vertices, n_triangles = merge.layout.vertices, merge.layout.faces
        seam_rows = merge.rows
        merge = None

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
                              seams=seam_rows, resolved=resolved, quality=quality)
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
        for c in report["chunks"]:
            if c["status"] == "failed":
                log.error("chunk %d (core box %s) could not be meshed: %s", c["id"], c["core"],
                          c["message"])
        log.info("mesh quality: %d open edges (%d within 0.5 of a seam line), %d non-manifold "
                 "edges, %d connected components, %d seam vertices welded; largest seam gap "
                 "before closing %.3g", quality["open_edges"], quality["open_edges_near_seams"],
                 quality["non_manifold_edges"], quality["components"],
                 quality["welded_vertices"],
                 max([row["largest_gap"] for row in seam_rows], default=0.0))
        return report

    return on_root(comm, finish)


def _final_parts(comm, results, my_plans, merge, config, bbox_xy):
    """Collective. Each chunk of this rank becomes its final part (welded vertices removed,
    global vertex numbers) and hands its share of the merged mesh's figures to rank 0.
    Returns (parts, quality on rank 0 / None elsewhere); lets go of the unwelded meshes."""
    rank = comm.Get_rank()
    xs, ys = seam_lines(bbox_xy, *config.grid)
    pieces, parts, error = [], {}, None
    try:
        for r in results:  # each chunk becomes its final part; the unwelded mesh is let go
            plan = my_plans[r.chunk.id]
            on_seam = seam_vertex_mask(r.mesh, r.chunk, *config.grid)
            index = global_indices(r.mesh.n_vertices, plan)
            pieces.append(part_quality(r.mesh, on_seam, index, r.chunk.id, xs, ys))
            parts[r.chunk.id] = finalize_part(r.mesh, plan)
            r.mesh = None
    except MemoryError as exc:
        error = ChunkError(f"rank {rank}: out of memory assembling its chunks: {exc}")
    raise_if_any(comm, error)
    pieces = comm.gather(pieces, root=0)
    quality = on_root(comm, lambda p=pieces: merge.quality(p, xs, ys), broadcast=False)
    del pieces
    return parts, quality


OUTPUT_FORMATS = {".ply": "ply", ".h5": "h5", ".hdf5": "h5"}


def output_format(path: str) -> str:
    """"ply" or "h5", from the output's extension."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in OUTPUT_FORMATS:
        raise ConfigError(f"{path}: output must end in .ply, .h5 or .hdf5")
    return OUTPUT_FORMATS[ext]


@dataclass
class MergePlan:
    """Rank 0: where every chunk goes in the merged mesh, the seam strips and welds."""

    layout: Layout
    rows: list[dict]                   # per seam figures
    welded: int                        # vertices welded onto a neighbour's
    positions: dict                    # global index -> xyz of the strips' vertices

    def quality(self, pieces, xs, ys) -> dict:
        figures = merged_quality([p for part in pieces for p in part],
                                 self.layout.strip_faces, self.positions, xs, ys)
        return {"vertices": self.layout.vertices, "triangles": self.layout.faces,
                **figures, "welded_vertices": self.welded,
                "strip_triangles": int(len(self.layout.strip_faces))}


def plan_merge(borders, sizes, config, cell: float, bbox_xy) -> MergePlan:
    """Rank 0: zip every interior seam from the gathered polylines, weld the vertices the
    strips join within the weld tolerance, and lay the chunks out in the merged mesh."""
    curves = {cid: seams for part in borders for cid, seams, _ in part}
    positions = seam_positions(curves)
    strips, rows, reps = [], [], {}
    if config.merge == "zip":
        strips, rows = close_seams(borders, config, cell, bbox_xy)
        tolerance = (config.weld_tolerance if config.weld_tolerance is not None
                     else WELD_FRACTION * cell)
        if tolerance > 0:
            reps = plan_welds(weld_candidates(strips, positions, tolerance))
            strips = apply_welds(strips, reps, border_edge_uses(curves, reps))
        for row in rows:
            row["weld_tolerance"] = tolerance
    layout = plan_layout({cid: n for part in sizes for cid, n in part.items()}, reps, strips)
    used = {v for tri in strips for v in tri}
    positions = {layout.global_index(*v): p for v, p in positions.items() if v in used}
    return MergePlan(layout, rows, len(reps), positions)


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
