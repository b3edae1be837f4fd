"""Meshing one chunk from its points: normals, then Poisson on the shared lattice with trimming,
ball pivoting or alpha shapes, then exact clipping at the core box with the seam polylines
(merge "zip") or a centroid crop (merge "crop").

No MPI here: a chunk is processed the same way whichever rank owns it, which is why the merged
mesh does not depend on the number of ranks.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..config import ReconstructionConfig
from ..errors import ChunkError
from ..geometry.borders import ChunkBorders, seam_borders, seam_folds
from ..geometry.clip import clip_to_box
from ..geometry.grid import Chunk
from ..geometry.mesh import Mesh, crop_to_box, drop_vertices, keep_triangles, vertex_normals
from ..geometry.run import RunGeometry
from ..geometry.spacing import cloud_spacing
from ..geometry.topology import edge_manifold
from ..store.filters import duplicate_tolerance, merge_duplicates
from ..store.inputs import PointCloud
from .coverage import area_probes, chunk_coverage, probe_points
from .lattice import lattice_cell, lattice_cube, lattice_margin
from .methods import ALPHA_SPACINGS, RADII_SPACINGS, alpha_shape, ball_pivoting, poisson
from .normals import (
    estimate_normals,
    estimate_normals_radius,
    orient_consistent_tangent_planes,
    orient_towards_direction,
    orient_towards_point,
)
from .trim import auto_support_radius, density_threshold, support_mask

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
    folds: list = field(default_factory=list)    # seam-plane edges two own triangles use
    parameters: dict = field(default_factory=dict)  # resolved method parameters (radii, alpha)
    started: float | None = None   # seconds into the run when the rank began the chunk
    reused: bool = False           # taken from the work directory, not computed by this run
    surface_seconds: float | None = None  # of ``seconds``, stage 1 (normals and the method)
    # a cut of one shared mesh (distributed solve): its vertices that other chunks' triangles
    # also use, as (local indices, indices in the shared mesh); None for a chunk's own solve
    shared: tuple | None = None
    # coverage.chunk_coverage: how many of the chunk's probe points its mesh covers
    coverage: dict | None = None

    def summary(self, rank: int) -> dict:
        covered = self.coverage or {}
        fraction = (covered["covered"] / covered["probes"] if covered.get("probes") else None)
        return chunk_summary(
            self, rank, self.mesh.n_vertices, self.mesh.n_triangles, self.status,
            depth=self.depth, support_radius=self.support_radius,
            density_threshold=self.density_threshold, cell_width=self.cell_width,
            **self.parameters, message=self.message,
            surface_seconds=None if self.surface_seconds is None
            else round(self.surface_seconds, 3),
            coverage=None if fraction is None else round(fraction, 4),
            coverage_probes=covered.get("probes"), coverage_covered=covered.get("covered"),
            **ground_figures(covered))

    def borders(self) -> ChunkBorders:
        """What the merge plan needs of this chunk's edges (rank 0 gathers them)."""
        return ChunkBorders(self.chunk.id, self.seams, self.corners, self.folds, self.shared)


def ground_figures(covered: dict) -> dict:
    """The report row's figures of the ground a chunk's mesh covers (coverage.area_probes):
    none where not measured."""
    if "area" not in covered:
        return {}
    probes = covered.get("area_probes")
    return {"input_area": round(covered["area"], 3),
            "coverage_area": (round(covered["area_covered"] / probes, 4) if probes
                              else None),
            "uncovered_xy": covered.get("uncovered_xy")}


def chunk_summary(outcome, rank: int, n_vertices: int, n_triangles: int, status: str,
                  **figures) -> dict:
    """A chunk's row in the report: where it is, who did it, its points and mesh, when and how
    long; ``figures`` what its stages measured. ``outcome``: a ChunkResult, a ChunkSurface or
    a kept one (chunk, points, points_read, seconds, started, reused)."""
    chunk = outcome.chunk
    return {"id": chunk.id, "ix": chunk.ix, "iy": chunk.iy, "rank": rank,
            "core": chunk.core.as_list(), "padded": chunk.padded.as_list(),
            "points": outcome.points, "points_read": outcome.points_read,
            "vertices": n_vertices, "triangles": n_triangles,
            "seconds": round(outcome.seconds, 3), "status": status, "message": "",
            **figures,
            "started": None if outcome.started is None else round(outcome.started, 3),
            "reused": outcome.reused}


def colours_of(cloud: PointCloud, rgb_max: int) -> np.ndarray | None:
    """Input RGB scaled to [0, 1] (8-bit or 16-bit by the store's largest value), or None
    when the store has no colour or only zeros (LiDAR tiles often carry blank RGB fields)."""
    if cloud.rgb is None or rgb_max <= 0:
        return None
    return cloud.rgb.astype(np.float64) / (255.0 if rgb_max <= 255 else 65535.0)


def chunk_normals(cloud: PointCloud, config: ReconstructionConfig, threads: int) -> np.ndarray:
    """The points' normals: the store's when it carries them (unless re-estimation is asked
    for), else PCA over the configured neighbourhood, oriented as configured. The chunk's whole
    padded cloud is used, so both sides of a seam see the same neighbourhoods there."""
    nc = config.normals
    if cloud.normal is not None and not nc.reestimate:
        normals = cloud.normal.astype(np.float64)
        return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if nc.neighbourhood == "knn":
        normals = estimate_normals(cloud.xyz, nc.k, workers=threads)
    else:
        normals = estimate_normals_radius(cloud.xyz, nc.radius,
                                          nc.k if nc.neighbourhood == "hybrid" else None,
                                          workers=threads)
    if nc.orient == "sensor":
        return orient_towards_point(cloud.xyz, normals, nc.sensor)
    if nc.orient == "tangent":
        return orient_consistent_tangent_planes(cloud.xyz, normals, nc.k)
    return orient_towards_direction(normals)


@dataclass
class ChunkSurface:
    """A chunk between its two stages: the method's surface, not yet trimmed by density nor
    clipped. Poisson densities stay with it so the threshold can be agreed over all chunks."""

    chunk: Chunk
    mesh: Mesh
    densities: np.ndarray | None   # Poisson only
    keep: np.ndarray | None        # Poisson only: vertices within the support radius
    points: int
    points_read: int
    seconds: float
    details: dict
    started: float | None = None
    reused: bool = False
    # the vertices whose densities count towards the agreed threshold (None: all); a surface
    # cut from one shared mesh counts only those in its core box, so each vertex counts once
    counted: np.ndarray | None = None
    ids: np.ndarray | None = None  # a cut of one shared mesh: each vertex's index in it
    probes: np.ndarray | None = None  # an even sample of the core points (coverage.py)
    ground: tuple | None = None  # (area probes, the ground the core stands for): coverage.py

    def summary(self, rank: int) -> dict:
        return surface_summary(self, rank, self.mesh.n_vertices, self.mesh.n_triangles)


def surface_summary(surface, rank: int, n_vertices: int, n_triangles: int) -> dict:
    """The row of a chunk whose surface is made but not yet trimmed and clipped (an
    independent chunk job): its figures are those of the untrimmed surface."""
    return chunk_summary(surface, rank, n_vertices, n_triangles, "done", **surface.details)


def mesh_chunk(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig, *,
               threads: int = 1, rgb_max: int = 0,
               geometry: RunGeometry | None = None) -> ChunkResult:
    """Mesh one chunk on its own (the density quantile of its own vertices). The pipeline runs
    the two stages itself, with one density threshold for all chunks."""
    surface = surface_chunk(chunk, cloud, config, threads=threads, rgb_max=rgb_max,
                            geometry=geometry)
    if isinstance(surface, ChunkResult):
        return surface
    threshold = None
    if surface.densities is not None:
        threshold = density_threshold(surface.densities, config.poisson.density_quantile)
    return finish_chunk(surface, config, threshold)


def refuse_collinear(xyz: np.ndarray) -> None:
    """Points on one line (a wire, a survey line) bound no surface; every method would make
    up one. Flat but two-dimensional clouds (a roof) are fine."""
    sample = xyz[:: max(1, len(xyz) // 20_000)]
    singular = np.linalg.svd(sample - sample.mean(axis=0), compute_uv=False)
    if singular[0] == 0 and np.all(xyz == xyz[0]):
        raise ChunkError(f"the chunk's {len(xyz)} points all lie at one position "
                         f"{xyz[0].tolist()}: no surface to mesh")
    if singular[1] <= 1e-6 * singular[0]:
        raise ChunkError(f"the chunk's {len(xyz)} points are collinear: no surface to mesh")


def too_few_points(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig,
                   with_colours: bool) -> ChunkResult | None:
    """A chunk with too few points to mesh (fewer than the minimum, or than the normals'
    neighbours) as a ChunkResult "empty"; None when it has enough."""
    need = max(config.min_points, config.normals.k)
    if len(cloud) >= need:
        return None
    points = int(chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1]).sum())
    return ChunkResult(chunk, Mesh.empty(with_colours), "empty", points, len(cloud), 0.0,
                       message=f"{len(cloud)} points, fewer than {need}")


def without_duplicates(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig,
                       tolerance: float | None, with_colours: bool):
    """The chunk's points without their duplicates (filters.merge_duplicates) and how many of
    its core points went (each point is in one core box: the counts add up over the run); a
    ChunkResult "empty" instead when too few distinct points are left. ``tolerance`` None:
    from this chunk's own spacing."""
    if tolerance is None:
        tolerance = duplicate_tolerance(config.filters, cloud_spacing(cloud.xyz))
    thinned, dropped = merge_duplicates(cloud, tolerance)
    core = chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1])
    merged = int((dropped & core).sum())
    sparse = too_few_points(chunk, thinned, config, with_colours)
    if sparse is not None:
        sparse.points, sparse.points_read = int(core.sum()), len(cloud)
        sparse.message += f" once {int(dropped.sum())} duplicates of other points are left out"
        return sparse, merged
    return thinned, merged


@dataclass
class OrientedCloud:
    """A chunk's points ready for a surface: without their duplicates, with their normals,
    and how many of its core points were duplicates."""

    cloud: PointCloud
    normals: np.ndarray
    merged: int


def oriented_cloud(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig,
                   tolerance: float | None, threads: int,
                   with_colours: bool) -> OrientedCloud | ChunkResult:
    """What every solve does first with a chunk's points (the chunk-by-chunk surface and the
    distributed solve's points alike): a ChunkResult "empty" where too few points are left,
    ChunkError where they bound no surface (collinear), else the points without their
    duplicates (``tolerance``; None: from the chunk's own spacing) and their normals, estimated
    over the whole padded cloud so that both sides of a seam see the same neighbourhoods."""
    sparse = too_few_points(chunk, cloud, config, with_colours)
    if sparse is not None:
        return sparse
    refuse_collinear(cloud.xyz)
    thinned, merged = without_duplicates(chunk, cloud, config, tolerance, with_colours)
    if isinstance(thinned, ChunkResult):
        return thinned
    return OrientedCloud(thinned, chunk_normals(thinned, config, threads), merged)


def surface_chunk(chunk: Chunk, cloud: PointCloud, config: ReconstructionConfig, *,
                  threads: int = 1, rgb_max: int = 0, geometry: RunGeometry | None = None):
    """Stage 1: normals and the method's surface (a ChunkSurface), or a ChunkResult "empty".
    With the run's ``geometry`` Poisson runs on its global lattice and trims by its support
    radius, ball radii and alpha follow from its 3-D spacing, and duplicates closer than its
    tolerance are left out; without one (a chunk alone) the chunk measures its own."""
    cell = lattice_origin = support_radius = spacing = duplicate_tolerance = None
    if geometry is not None:
        cell, lattice_origin, support_radius = geometry.cell, geometry.origin, geometry.support
        spacing, duplicate_tolerance = geometry.spacing, geometry.duplicates
    start = time.perf_counter()
    with_colours = cloud.rgb is not None and rgb_max > 0
    sparse = too_few_points(chunk, cloud, config, with_colours)
    if sparse is not None:
        sparse.seconds = time.perf_counter() - start
        return sparse
    core = chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1])
    points, probes, points_read = int(core.sum()), probe_points(cloud.xyz[core]), len(cloud)
    ground = area_probes(cloud.xyz, core)
    oriented = oriented_cloud(chunk, cloud, config, duplicate_tolerance, threads, with_colours)
    if isinstance(oriented, ChunkResult):
        oriented.seconds = time.perf_counter() - start
        return oriented
    cloud, normals, merged = oriented.cloud, oriented.normals, oriented.merged
    colours_in = colours_of(cloud, rgb_max)
    if spacing is None and config.method != "poisson":  # radii and alpha follow from it
        spacing = cloud_spacing(cloud.xyz, dims=3)
    details: dict = {"duplicates_merged": merged}
    densities = keep = None
    if config.method == "poisson":
        mesh, densities, keep = _poisson_chunk(cloud, normals, colours_in, config, threads, cell,
                                               lattice_origin, support_radius, details)
    else:
        if config.method == "bpa":
            radii = config.bpa.radii or tuple(f * spacing for f in RADII_SPACINGS)
            details["radii"] = [float(r) for r in radii]
            surface = ball_pivoting(cloud.xyz, normals, colours_in, radii,
                                    config.bpa.clustering, config.bpa.angle_threshold,
                                    config.bpa.fill_holes)
        else:
            alpha = config.alpha.alpha or ALPHA_SPACINGS * spacing
            details["alpha"] = float(alpha)
            surface = alpha_shape(cloud.xyz, colours_in, alpha)
        # only the input points that triangles use
        mesh = keep_triangles(_as_mesh(surface, with_colours),
                              np.ones(surface.n_triangles, dtype=bool))
    if not np.all(np.isfinite(mesh.vertices)):
        raise ChunkError(f"chunk {chunk.id}: {config.method} returned non-finite vertices")
    log.debug("chunk %d: %d points read, %s surface of %d triangles before trimming, %.1f s",
              chunk.id, len(cloud), config.method, mesh.n_triangles,
              time.perf_counter() - start)
    if config.method != "poisson":  # radii and alpha follow from it, and the coverage radius
        details["point_spacing"] = float(spacing)
    return ChunkSurface(chunk, mesh, densities, keep, points, points_read,
                        time.perf_counter() - start, details, probes=probes, ground=ground)


def finish_chunk(surface: ChunkSurface, config: ReconstructionConfig,
                 threshold: float | None) -> ChunkResult:
    """Stage 2: trim (Poisson: density below ``threshold``, or outside the support), then clip
    exactly at the core box with the seam polylines (merge "zip") or crop by centroid."""
    start = time.perf_counter()
    chunk, mesh, details = surface.chunk, surface.mesh, surface.details
    if surface.densities is not None:
        mesh = drop_vertices(mesh, (surface.densities >= threshold) & surface.keep)
        details["density_threshold"] = float(threshold)
    removed = 0
    if config.method != "alpha":  # an alpha shape's inner faces are the method's own
        # Poisson's iso-surface (and pivoting, rarely) can give an edge three triangles
        mesh, removed = edge_manifold(mesh)
    seams, corners, folds = {}, {}, []
    if config.merge == "zip":
        mesh = clip_to_box(mesh, chunk.core)
        seams, corners = seam_borders(mesh, chunk, *config.grid)
        folds = seam_folds(mesh, chunk, *config.grid)
    else:
        mesh = crop_to_box(mesh, chunk.core)
    # from the clipped triangles: the method's own normals would be those of the uncut surface
    mesh.normals = vertex_normals(mesh.vertices, mesh.triangles)
    coverage = chunk_coverage(mesh.vertices, surface.probes,
                              details.get("cell") or details.get("point_spacing"), surface.ground)
    seconds = surface.seconds + time.perf_counter() - start
    log.info("chunk %d: %d points read, %s, %d triangles, %.1f s", chunk.id,
             surface.points_read, config.method, mesh.n_triangles, seconds)
    return ChunkResult(chunk, mesh, "done", surface.points, surface.points_read, seconds,
                       depth=details.get("depth"), support_radius=details.get("support_radius"),
                       density_threshold=details.get("density_threshold"),
                       cell_width=details.get("cell"), seams=seams, corners=corners,
                       folds=folds,
                       parameters={**{k: v for k, v in details.items()
                                      if k in ("radii", "alpha", "point_spacing",
                                               "duplicates_merged")},
                                   "non_manifold_triangles_removed": removed},
                       started=surface.started, reused=surface.reused,
                       surface_seconds=surface.seconds, coverage=coverage)


def _as_mesh(surface, with_colours: bool) -> Mesh:
    colours = (np.clip(np.rint(surface.colors * 255), 0, 255).astype(np.uint8)
               if with_colours and surface.colors is not None else None)
    return Mesh(surface.vertices, surface.triangles, colours)


def _poisson_chunk(cloud, normals, colours_in, config, threads, cell, lattice_origin,
                   support_radius, details):
    """Screened Poisson on the shared lattice; its vertex densities, and which vertices lie
    within the x-y support radius of the chunk's points."""
    extent = float(np.max(np.ptp(cloud.xyz, axis=0)))
    if cell is None:  # called alone: this chunk's own extent decides
        cell = lattice_cell(extent, config)
    if lattice_origin is None:
        lattice_origin = cloud.xyz.min(axis=0)
    lattice = lattice_cube(cloud.xyz, cell, lattice_origin,
                           lattice_margin(extent, cell, config.poisson.scale))
    pc = config.poisson
    surface = poisson(cloud.xyz, normals, colours_in, depth=lattice.depth,
                      samples_per_node=pc.samples_per_node,
                      point_weight=pc.point_weight, full_depth=pc.full_depth,
                      linear_fit=pc.linear_fit, threads=threads, lattice=lattice)
    mesh = _as_mesh(surface, colours_in is not None)
    radius = support_radius or pc.support_radius
    if radius is None:  # called alone: this chunk's own spacing decides
        radius = auto_support_radius(pc.support_spacings, cloud_spacing(cloud.xyz), cell)
    keep = support_mask(mesh.vertices, cloud.xyz[:, :2], radius)
    details.update(depth=lattice.depth, support_radius=float(radius), cell=float(cell))
    return mesh, surface.densities, keep


