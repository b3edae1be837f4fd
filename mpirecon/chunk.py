"""Meshing one chunk from its points: normals, surface, trimming, crop to the core box.

No MPI here: a chunk is processed the same way whichever rank owns it, which is why the merged
mesh does not depend on the number of ranks.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from .config import DEFAULT_DEPTH, ReconstructionConfig
from .errors import ChunkError
from .grid import Chunk
from .mesh import Mesh, crop_to_box, drop_vertices
from .normals import estimate_normals, orient_towards_direction
from .readers import PointCloud
from .surface import (density_threshold, depth_for_resolution, median_spacing_xy, poisson,
                      support_mask)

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
    message: str = ""

    def summary(self, rank: int) -> dict:
        return {"id": self.chunk.id, "ix": self.chunk.ix, "iy": self.chunk.iy, "rank": rank,
                "core": self.chunk.core.as_list(), "padded": self.chunk.padded.as_list(),
                "points": self.points, "points_read": self.points_read,
                "vertices": self.mesh.n_vertices, "triangles": self.mesh.n_triangles,
                "seconds": round(self.seconds, 3), "status": self.status, "depth": self.depth,
                "support_radius": self.support_radius,
                "density_threshold": self.density_threshold, "message": self.message}


def colours_of(cloud: PointCloud, rgb_max: int) -> np.ndarray | None:
    """Input RGB scaled to [0, 1] (8-bit or 16-bit by the store's largest value), or None
    when the store has no colour or only zeros (LiDAR tiles often carry blank RGB fields)."""
    if cloud.rgb is None or rgb_max <= 0:
        return None
    return cloud.rgb.astype(np.float64) / (255.0 if rgb_max <= 255 else 65535.0)


def chunk_depth(cloud: PointCloud, config: ReconstructionConfig) -> int:
    """Octree depth: given, or derived from --resolution and this chunk's extent."""
    pc = config.poisson
    if pc.resolution is None:
        return pc.depth if pc.depth is not None else DEFAULT_DEPTH
    extent = float(np.max(cloud.xyz.max(axis=0) - cloud.xyz.min(axis=0)))
    return depth_for_resolution(extent, pc.resolution, pc.scale)


def mesh_chunk(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig, *,
               threads: int = 1, rgb_max: int = 0) -> ChunkResult:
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
    depth = chunk_depth(cloud, config)
    pc = config.poisson
    surface = poisson(cloud.xyz, normals, colours_of(cloud, rgb_max), depth=depth,
                      scale=pc.scale, samples_per_node=pc.samples_per_node,
                      point_weight=pc.point_weight, full_depth=pc.full_depth,
                      linear_fit=pc.linear_fit, threads=threads)
    colours = (np.clip(np.rint(surface.colors * 255), 0, 255).astype(np.uint8)
               if with_colours and surface.colors is not None else None)
    mesh = Mesh(surface.vertices, surface.triangles, colours)
    threshold = density_threshold(surface.densities, pc.density_quantile)
    radius = pc.support_radius
    if radius is None:
        radius = pc.support_spacings * median_spacing_xy(cloud.xyz[:, :2])
    keep = (surface.densities >= threshold) & support_mask(mesh.vertices, cloud.xyz[:, :2],
                                                           radius)
    mesh = crop_to_box(drop_vertices(mesh, keep), chunk.core)
    if not np.all(np.isfinite(mesh.vertices)):
        raise ChunkError(f"chunk {chunk.id}: Poisson returned non-finite vertices")
    seconds = time.perf_counter() - start
    log.info("chunk %d: %d points read, depth %d, %d triangles, %.1f s", chunk.id, len(cloud),
             depth, mesh.n_triangles, seconds)
    return ChunkResult(chunk, mesh, "done", points, len(cloud), seconds, depth=depth,
                       support_radius=float(radius), density_threshold=float(threshold))
