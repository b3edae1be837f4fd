"""Meshing one chunk from its points: normals, Poisson on the shared lattice, trimming, then
exact clipping at the core box with the seam polylines (merge "zip") or a centroid crop
(merge "crop").

No MPI here: a chunk is processed the same way whichever rank owns it, which is why the merged
mesh does not depend on the number of ranks.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from .config import DEFAULT_DEPTH, ReconstructionConfig
from .errors import ChunkError
from .grid import Chunk
from .clip import clip_to_box
from .mesh import Mesh, crop_to_box, drop_vertices
from .normals import estimate_normals, orient_towards_direction
from .readers import PointCloud
from .seams import directed_boundary_edges, seam_curves
from .stitch import neighbour_sides
from .surface import (cell_for_depth, density_threshold, lattice_cube, lattice_margin,
                      median_spacing_xy, poisson, support_mask)

log = logging.getLogger(__name__)


@dataclass
class ChunkResult:
    chunk: Chunk
    mesh: Mesh
    status: str            # "done" | "empty"
    points: int            # points in the core box
    points_read: int       # points in the padded box (what was meshed)
    seconds: float
    depth: int | None = None
    support_radius: float | None = None
    density_threshold: float | None = None
    cell_width: float | None = None
    message: str = ""
    seams: dict = field(default_factory=dict)    # side -> SeamCurves (merge "zip")
    corners: dict = field(default_factory=dict)  # interior grid corner -> {(chunk, vertex)}

    def summary(self, rank: int) -> dict:
        return {"id": self.chunk.id, "ix": self.chunk.ix, "iy": self.chunk.iy, "rank": rank,
                "core": self.chunk.core.as_list(), "padded": self.chunk.padded.as_list(),
                "points": self.points, "points_read": self.points_read,
                "vertices": self.mesh.n_vertices, "triangles": self.mesh.n_triangles,
                "seconds": round(self.seconds, 3), "status": self.status, "depth": self.depth,
                "support_radius": self.support_radius,
                "density_threshold": self.density_threshold, "cell_width": self.cell_width,
                "message": self.message}


def colours_of(cloud: PointCloud, rgb_max: int) -> np.ndarray | None:
    """Input RGB scaled to [0, 1] (8-bit or 16-bit by the store's largest value), or None
    when the store has no colour or only zeros (LiDAR tiles often carry blank RGB fields)."""
    if cloud.rgb is None or rgb_max <= 0:
        return None
    return cloud.rgb.astype(np.float64) / (255.0 if rgb_max <= 255 else 65535.0)


def lattice_cell(extent: float, config: ReconstructionConfig) -> float:
    """The finest Poisson cell width: --resolution, or what --depth gives a chunk of this
    extent (the largest chunk's extent, when the pipeline plans the grid)."""
    pc = config.poisson
    if pc.resolution is not None:
        return pc.resolution
    return cell_for_depth(extent, pc.depth if pc.depth is not None else DEFAULT_DEPTH)


def mesh_chunk(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig, *,
               threads: int = 1, rgb_max: int = 0, cell: float | None = None,
               lattice_origin=None, support_radius: float | None = None) -> ChunkResult:
    """Mesh one chunk. With ``cell`` (and ``lattice_origin``, the same for every chunk), Poisson
    runs on the global lattice of that cell width; otherwise its cube fits this chunk alone."""
    start = time.perf_counter()
    points = int(chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1]).sum())
    with_colours = cloud.rgb is not None and rgb_max > 0
    if len(cloud) < config.min_points:
        return ChunkResult(chunk, Mesh.empty(with_colours), "empty", points, len(cloud),
                           time.perf_counter() - start,
                           message=f"{len(cloud)} points, fewer than {config.min_points}")
    if cloud.normal is not None and not config.normals.reestimate:
        normals = cloud.normal.astype(np.float64)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    else:
        normals = orient_towards_direction(
            estimate_normals(cloud.xyz, config.normals.k, workers=threads))
    extent = float(np.max(np.ptp(cloud.xyz, axis=0)))
    if cell is None:  # called alone: this chunk's own extent decides
        cell = lattice_cell(extent, config)
    if lattice_origin is None:
        lattice_origin = cloud.xyz.min(axis=0)
    lattice = lattice_cube(cloud.xyz, cell, lattice_origin, lattice_margin(extent, cell))
    depth = lattice.depth
    pc = config.poisson
    surface = poisson(cloud.xyz, normals, colours_of(cloud, rgb_max), depth=depth,
                      samples_per_node=pc.samples_per_node,
                      point_weight=pc.point_weight, full_depth=pc.full_depth,
                      linear_fit=pc.linear_fit, threads=threads, lattice=lattice)
    colours = (np.clip(np.rint(surface.colors * 255), 0, 255).astype(np.uint8)
               if with_colours and surface.colors is not None else None)
    mesh = Mesh(surface.vertices, surface.triangles, colours)
    threshold = density_threshold(surface.densities, pc.density_quantile)
    radius = support_radius or pc.support_radius
    if radius is None:  # called alone: this chunk's own spacing decides
        radius = pc.support_spacings * median_spacing_xy(cloud.xyz[:, :2])
    keep = (surface.densities >= threshold) & support_mask(mesh.vertices, cloud.xyz[:, :2],
                                                           radius)
    mesh = drop_vertices(mesh, keep)
    if not np.all(np.isfinite(mesh.vertices)):
        raise ChunkError(f"chunk {chunk.id}: Poisson returned non-finite vertices")
    seams, corners = {}, {}
    if config.merge == "zip":
        mesh = clip_to_box(mesh, chunk.core)
        seams, corners = seam_borders(mesh, chunk, *config.grid)
    else:
        mesh = crop_to_box(mesh, chunk.core)
    seconds = time.perf_counter() - start
    log.info("chunk %d: %d points read, depth %d, %d triangles, %.1f s", chunk.id, len(cloud),
             depth, mesh.n_triangles, seconds)
    return ChunkResult(chunk, mesh, "done", points, len(cloud), seconds, depth=depth,
                       support_radius=float(radius), density_threshold=float(threshold),
                       cell_width=float(cell), seams=seams, corners=corners)


def seam_borders(mesh: Mesh, chunk: Chunk, nx: int, ny: int):
    """The chunk's boundary polylines on each side that faces a neighbour, and its vertices on
    each interior grid corner (where four seams meet)."""
    core = chunk.core
    border = directed_boundary_edges(mesh.triangles)  # one pass over the mesh for all sides
    seams = {side: seam_curves(mesh, chunk.id, side, getattr(core, side), border)
             for side in neighbour_sides(chunk.ix, chunk.iy, nx, ny)}
    corners = {}
    for gx, x in ((chunk.ix, core.xmin), (chunk.ix + 1, core.xmax)):
        for gy, y in ((chunk.iy, core.ymin), (chunk.iy + 1, core.ymax)):
            if 0 < gx < nx and 0 < gy < ny:
                at = np.flatnonzero((mesh.vertices[:, 0] == x) & (mesh.vertices[:, 1] == y))
                corners[(gx, gy)] = {(chunk.id, int(i)) for i in at}
    return seams, corners
