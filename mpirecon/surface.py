"""Surface reconstruction from oriented points: one function per method, plus trimming.

Functions take and return numpy arrays; Open3D is imported here and nowhere else, lazily, so
that the pure parts of mpirecon import without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import ChunkError


@dataclass
class SurfaceMesh:
    vertices: np.ndarray              # (V, 3) float64
    triangles: np.ndarray             # (F, 3) int64
    colors: np.ndarray | None = None  # (V, 3) float in [0, 1]
    densities: np.ndarray | None = None

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)


@dataclass(frozen=True)
class Lattice:
    """A Poisson octree cube placed on a global lattice: its corner ``corner`` is a lattice
    point and its side is 2^depth cells of ``cell``. Two chunks with cubes on the same lattice
    solve on the same finest cells where they overlap, so their surfaces agree far better at
    the seam than with cubes fitted to each chunk's points."""

    corner: tuple[float, float, float]
    cell: float
    depth: int

    @property
    def side(self) -> float:
        return self.cell * 2 ** self.depth


MARGIN_FRACTION = 0.05  # of the chunk's extent, on each side (Poisson's own default)
MARGIN_CELLS = 8        # at least this many cells


def lattice_margin(extent: float, cell: float) -> float:
    """Room left between a chunk's points and the faces of its Poisson cube."""
    return max(MARGIN_FRACTION * extent, MARGIN_CELLS * cell)


def cell_for_depth(extent: float, depth: int) -> float:
    """Lattice cell width at which a chunk of the given extent, with lattice_margin on both
    sides and one cell of alignment slack, fits 2^depth cells: the meaning of --depth when
    all chunks share one lattice."""
    n = 2 ** depth
    candidates = [(1 + 2 * MARGIN_FRACTION) * extent / max(n - 2, 1)]
    if n > 2 * MARGIN_CELLS + 2:
        candidates.append(extent / (n - 2 * MARGIN_CELLS - 2))
    return max(candidates)


def lattice_cube(xyz: np.ndarray, cell: float, origin, margin: float) -> Lattice:
    """The smallest lattice cube (lattice through ``origin`` with spacing ``cell``) holding
    the points with ``margin`` to spare on every side (Poisson's own default is 5%)."""
    lo = xyz.min(axis=0) - margin
    hi = xyz.max(axis=0) + margin
    origin = np.asarray(origin, dtype=np.float64)
    corner = origin + np.floor((lo - origin) / cell) * cell
    need = float(np.max(hi - corner))
    depth = max(1, int(math.ceil(math.log2(max(need / cell, 1.0)))))
    return Lattice(tuple(float(v) for v in corner), float(cell), depth)


def poisson(xyz: np.ndarray, normals: np.ndarray, colors: np.ndarray | None, *, depth: int,
            scale: float = 1.1, samples_per_node: float = 1.5, point_weight: float = 2.0,
            full_depth: int = 5, linear_fit: bool = False, threads: int = 1,
            lattice: Lattice | None = None) -> SurfaceMesh:
    """Open3D's screened Poisson. Runs in coordinates relative to a local corner so that
    georeferenced values (10^6) keep their precision; results are shifted back in float64.

    With a ``lattice``, two extra samples at opposite corners of its cube make Open3D's
    bounding cube exactly that cube (scale 1), and ``depth``/``scale`` are ignored. The two
    samples lie outside the data by the lattice margin; the support trim removes the little
    surface they make."""
    import open3d as o3d

    if len(xyz) < 3:
        raise ChunkError(f"Poisson needs at least 3 points, got {len(xyz)}")
    points, point_normals, point_colors = xyz, normals, colors
    if lattice is not None:
        origin = np.asarray(lattice.corner)
        depth, scale = lattice.depth, 1.0
        anchors = np.array([[0.0, 0.0, 0.0], [lattice.side] * 3]) + origin
        points = np.vstack([xyz, anchors])
        point_normals = np.vstack([normals, [[0.0, 0.0, 1.0]] * 2])
        if colors is not None:
            point_colors = np.vstack([colors, np.zeros((2, 3))])
    else:
        origin = xyz.min(axis=0)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points - origin)
    pcd.normals = o3d.utility.Vector3dVector(point_normals)
    if point_colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(point_colors)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=int(depth), width=0.0, scale=float(scale), linear_fit=bool(linear_fit),
            n_threads=int(threads), full_depth=int(full_depth),
            samples_per_node=float(samples_per_node), point_weight=float(point_weight))
    vertices = np.asarray(mesh.vertices, dtype=np.float64) + origin
    triangles = np.asarray(mesh.triangles, dtype=np.int64)
    out_colors = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
    return SurfaceMesh(vertices, triangles, out_colors, np.asarray(densities, dtype=np.float64))


def density_threshold(densities: np.ndarray, quantile: float) -> float:
    """Density below which vertices are trimmed: the given quantile of the vertex densities."""
    if quantile <= 0 or len(densities) == 0:
        return -math.inf
    return float(np.quantile(densities, quantile))


def support_mask(vertices: np.ndarray, support_xy: np.ndarray, radius: float) -> np.ndarray:
    """True for vertices whose horizontal distance to the nearest input point is at most
    ``radius``. Poisson closes every hole; this removes the surface it invents over x-y areas
    with no data (a data gap, the outside of a block), while walls (above their footprints,
    next to roof and ground points) stay."""
    if len(vertices) == 0:
        return np.zeros(0, dtype=bool)
    if len(support_xy) == 0:
        return np.zeros(len(vertices), dtype=bool)
    dist, _ = cKDTree(support_xy).query(vertices[:, :2], k=1, distance_upper_bound=radius * 1.0001)
    return dist <= radius


def median_spacing_xy(xy: np.ndarray, sample: int = 20_000) -> float:
    """Median horizontal distance from a point to its nearest neighbour (on a fixed subsample
    so that the figure is deterministic and cheap)."""
    if len(xy) < 2:
        return 0.0
    step = max(1, len(xy) // sample)
    probe = xy[::step]
    dist, _ = cKDTree(xy).query(probe, k=2)
    positive = dist[:, 1][dist[:, 1] > 0]
    return float(np.median(positive)) if len(positive) else 0.0
