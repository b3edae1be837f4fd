"""The one mesh of the distributed solve, cut back into the chunks: each chunk's padded-box cut
(stage 1, read from the slab files that reach the rank's chunks only, with its densities,
support mask and colours) and its final part (stage 2: trimmed like any chunk, then the
triangles whose centroid lies in its core box, whole)."""

from __future__ import annotations

import logging
import time

import numpy as np
from scipy.spatial import cKDTree

from ..context import RunContext
from ..errors import InputError, SolveFailed
from ..geometry.arrays import distinct
from ..geometry.grid import Box, chunk_line
from ..geometry.mesh import Mesh, keep_triangles, used_vertices, vertex_normals
from ..geometry.topology import edge_use_counts, manifold_triangles
from ..store.filters import read_chunk
from ..surface.chunk import ChunkResult, ChunkSurface, colours_of
from ..surface.coverage import area_probes, chunk_coverage, probe_points
from ..surface.trim import support_mask
from .slabmesh import SlabCut, cut_slabs, slab_offsets, slabs_reaching

log = logging.getLogger(__name__)


def cut_surfaces(ctx: RunContext, slab_files, ranges, axis: int, reader, chunks, lattice,
                 progress, merged, solve_notes: dict, wait=None):
    """Each chunk's surface: the solver's mesh (``slab_files``: its slabs' headers, slab i covering
    ``ranges[i]`` along ``axis``, the slabs' (slabs.slab_axis), relative to the solver's cube
    ``lattice``) cut to its padded box, read from the slab files that reach this rank's chunks only
    (vertex order kept, so two chunks cut an edge they share alike), with its densities, the
    vertices within the support radius of its points, and the colours of the nearest points.
    ``merged``: the duplicates each chunk left out of the solve; ``solve_notes`` receives which
    slabs this rank read (slabs_read, for the report); ``wait(surface)``, where given, is what each
    surface becomes until the density threshold is agreed (run/waiting.py), so that the rank does
    not hold all its surfaces at once."""
    corner = np.asarray(lattice.corner)
    out, read = [], set()
    # a column of chunks at a time (a row, where the slabs follow y): the slab files that
    # reach it are read once for all its chunks, and the rank holds one column's cuts, not
    # all of its chunks' at once (a rank's columns lie side by side, so only the slabs across
    # a column line are read twice)
    for line in sorted({chunk_line(c, axis) for c in chunks}):
        column = [c for c in chunks if chunk_line(c, axis) == line]
        try:
            cuts, column_read = cut_boxes(slab_files, ranges, [c.padded for c in column],
                                          corner, lattice.cell, axis)
        except InputError as exc:
            raise SolveFailed(f"the distributed Poisson solve's mesh: {exc}") from None
        read.update(column_read)
        _surfaces_of_column(ctx, column, cuts, reader, lattice, progress, merged, wait, out)
        del cuts
    solve_notes["slabs_read"] = sorted(read)
    return sorted(out, key=lambda s: s.chunk.id)


def _surfaces_of_column(ctx: RunContext, chunks, cuts, reader, lattice, progress, merged,
                        wait, out: list) -> None:
    """cut_surfaces for one column's ``chunks`` and their ``cuts`` (emptied as it goes),
    appended to ``out``."""
    config, meta, geometry = ctx.config, ctx.meta, ctx.geometry
    corner = np.asarray(lattice.corner)
    for chunk in chunks:
        cut = cuts.pop(0)  # each chunk's cut dropped once it is a surface
        began = time.perf_counter()
        # read again, not kept from the read stage: the example's four chunks read in 0.08 s
        # of a 37 s run, where kept they would sit beside the solver (about 30 B a point: 0.9
        # GB a rank at 50 M points on 2 ranks)
        cloud = read_chunk(reader, chunk, config.filters, geometry.store_corner)
        core = chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1])
        points = int(core.sum())
        ground = area_probes(cloud.xyz, core)
        if len(cut.triangles) == 0:  # none of its ground covered
            out.append(ChunkResult(chunk, Mesh.empty(meta.has_colours), "empty", points,
                                   len(cloud), time.perf_counter() - began,
                                   message="the solve's surface does not reach this chunk",
                                   coverage={"area": ground[1]}))
            progress.chunk_done(len(cloud))
            continue
        mesh, density, ids = cut_mesh(cut, corner)
        mesh.colors = _colours(mesh.vertices, cloud, meta.rgb_max)
        keep = support_mask(mesh.vertices, cloud.xyz[:, :2], geometry.support)
        counted = chunk.core.contains(mesh.vertices[:, 0], mesh.vertices[:, 1])
        surface = ChunkSurface(chunk, mesh, density, keep, points, len(cloud),
                               time.perf_counter() - began,
                               {"depth": lattice.depth,
                                "support_radius": float(geometry.support),
                                "cell": float(geometry.cell), "extent_xy": tuple(meta.bbox_xy),
                                "duplicates_merged": merged.get(chunk.id, 0)},
                               counted=counted, ids=ids, probes=probe_points(cloud.xyz[core]),
                               ground=ground)
        surface.started = began - ctx.started
        out.append(wait(surface) if wait is not None else surface)
        del surface, mesh, density, ids, keep, counted
        progress.chunk_done(len(cloud))


def cut_boxes(slab_files, ranges, boxes, corner, margin: float, axis: int = 0):
    """The solver's mesh cut to each box (geometry/grid.Box, absolute x-y): the vertices
    inside it and the triangles with all three corners inside it (slabmesh.cut_slabs), from
    the slab files whose range along ``axis`` reaches one of the boxes (``margin`` to spare)
    and no other; and the indices of the slabs read."""
    offsets = slab_offsets(slab_files)
    wanted = sorted({i for box in boxes
                     for i in slabs_reaching(ranges, *box_span(box, axis), margin)})
    cuts = cut_slabs([slab_files[i] for i in wanted], [offsets[i] for i in wanted], boxes,
                     corner)
    return cuts, wanted


def box_span(box: Box, axis: int) -> tuple[float, float]:
    """A box's extent along ``axis`` (0: x, 1: y)."""
    return (box.xmin, box.xmax) if axis == 0 else (box.ymin, box.ymax)


def cut_mesh(cut: SlabCut, corner):
    """A box's cut as a mesh: the vertices its triangles use, in their order in the one mesh
    (float64, ``corner`` added back), its densities, and each vertex's id in the one mesh."""
    local = np.searchsorted(cut.ids, cut.triangles)
    used, index = used_vertices(len(cut.ids), local)
    xyz = np.asarray(cut.vertices[used], dtype=np.float64) + np.asarray(corner, np.float64)
    return (Mesh(xyz, index[local].astype(np.int64)),
            np.asarray(cut.densities[used], dtype=np.float64), cut.ids[used])


def _colours(xyz: np.ndarray, cloud, rgb_max: int) -> np.ndarray | None:
    """The colour of each vertex's nearest input point (the distributed solver carries no
    colours itself)."""
    colours = colours_of(cloud, rgb_max)
    if colours is None or len(cloud) == 0:
        return None
    _, nearest = cKDTree(cloud.xyz).query(xyz, k=1)
    return np.clip(np.rint(colours[nearest] * 255), 0, 255).astype(np.uint8)


def finish_shared(surface: ChunkSurface, config, threshold: float) -> ChunkResult:
    """Stage 2 of a surface cut from the shared mesh: trimmed as finish_chunk trims (density,
    support, then edges with more than two triangles), then the triangles whose centroid lies
    in the core box, whole (at the run's outer sides only those wholly inside them): every
    triangle of the shared mesh goes to one chunk, and the vertices at the cut are the shared
    mesh's own, which the merge makes one (weld.shared_vertex_reps). Normals are taken before
    the cut, over the padded box, so a vertex at the cut has the same normal in both chunks."""
    start = time.perf_counter()
    chunk, mesh = surface.chunk, surface.mesh
    alive = (surface.densities >= threshold) & surface.keep
    tri = mesh.triangles[alive[mesh.triangles].all(axis=1)]
    manifold = manifold_triangles(mesh.vertices, tri)
    tri = tri[manifold]
    normals = vertex_normals(mesh.vertices, tri)
    centroid = mesh.vertices[tri].mean(axis=1)
    mine = chunk.core.contains(centroid[:, 0], centroid[:, 1])
    extent = surface.details.get("extent_xy")
    if extent is not None:  # the run's outer sides: nothing past them (whole triangles)
        inside = Box(*extent, closed_x=True, closed_y=True).contains(mesh.vertices[:, 0],
                                                                     mesh.vertices[:, 1])
        mine &= inside[tri].all(axis=1)
    cut = keep_triangles(Mesh(mesh.vertices, tri, mesh.colors, normals), mine)
    coverage = chunk_coverage(cut.vertices, surface.probes, surface.details.get("cell"),
                              surface.ground)
    used, _ = used_vertices(mesh.n_vertices, tri[mine])  # which of the shared mesh's ids
    # a vertex that another chunk's triangles use too lies on an open edge of this part (the
    # fan around it changes hands at such an edge); the data's own borders come along, and
    # simply find no partner
    edges, uses = edge_use_counts(cut.triangles)
    shared = distinct(edges[uses == 1])
    seconds = surface.seconds + time.perf_counter() - start
    log.info("chunk %d: %d points read, poisson (distributed), %d triangles, %.1f s", chunk.id,
             surface.points_read, cut.n_triangles, seconds)
    details = surface.details
    return ChunkResult(chunk, cut, "done" if cut.n_triangles else "empty", surface.points,
                       surface.points_read, seconds, depth=details.get("depth"),
                       support_radius=details.get("support_radius"),
                       density_threshold=float(threshold), cell_width=details.get("cell"),
                       parameters={"non_manifold_triangles_removed": int((~manifold).sum()),
                                   "duplicates_merged": details.get("duplicates_merged", 0)},
                       started=surface.started, surface_seconds=surface.seconds,
                       shared=(shared, surface.ids[used][shared]), coverage=coverage)
