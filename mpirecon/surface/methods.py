"""Surface reconstruction from oriented points: one function per method (screened Poisson,
ball pivoting with its clustering, angle filter and hole filling, alpha shapes).

Functions take and return numpy arrays. Open3D, the engine of all three, is an optional
dependency imported inside the functions that call it (engine.import_open3d: a missing one is
a refusal naming the flag and the extra), so that the package and the default path, which
solves with PoissonRecon's programs instead, import and run without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import ChunkError
from ..geometry.arrays import sums_by_index
from ..geometry.spacing import cloud_spacing
from ..geometry.topology import triangle_edges
from .engine import import_open3d
from .lattice import Lattice


@dataclass
class SurfaceMesh:
    vertices: np.ndarray              # (V, 3) float64
    triangles: np.ndarray             # (F, 3) int64
    colors: np.ndarray | None = None  # (V, 3) float in [0, 1]
    densities: np.ndarray | None = None

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)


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
    o3d = import_open3d("--solver open3d (Open3D's Poisson, chunk by chunk)", poisson=True)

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


# ---- ball pivoting -------------------------------------------------------------------------------

RADII_SPACINGS = (1.5, 3.0, 6.0)  # automatic ball radii, in median point spacings


def cluster_points(xyz: np.ndarray, normals: np.ndarray, colors: np.ndarray | None,
                   size: float):
    """Points merged on a voxel grid of ``size`` (the clustering radius): each occupied voxel
    becomes the mean of its points, normals and colours. Voxels are counted from the lowest
    corner of the points' bounding box, so the result does not depend on point order."""
    keys = np.floor((xyz - xyz.min(axis=0)) / size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)

    def mean(values):
        return sums_by_index(inverse, values, len(counts)) / counts[:, None]

    merged_normals = mean(normals)
    merged_normals /= np.maximum(np.linalg.norm(merged_normals, axis=1, keepdims=True), 1e-12)
    return mean(xyz), merged_normals, mean(colors) if colors is not None else None


def face_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = vertices[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def angle_outliers(vertices: np.ndarray, triangles: np.ndarray, degrees: float) -> np.ndarray:
    """True for triangles whose normal deviates by more than ``degrees`` from the mean normal
    of the triangles sharing an edge with them (a triangle with no neighbour is kept)."""
    n = face_normals(vertices, triangles)
    edges = triangle_edges(triangles)
    face = np.tile(np.arange(len(triangles)), 3)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    edge_id = edge_id.reshape(-1)
    edge_sum = sums_by_index(edge_id, n[face], edge_id.max() + 1 if len(edge_id) else 0)
    # the others on each edge
    neighbour_sum = sums_by_index(face, edge_sum[edge_id] - n[face], len(n))
    length = np.linalg.norm(neighbour_sum, axis=1)
    has = length > 0
    cos = np.ones(len(n))
    cos[has] = (n[has] * neighbour_sum[has]).sum(axis=1) / length[has]
    return has & (cos < math.cos(math.radians(degrees)))


def ball_pivoting(xyz: np.ndarray, normals: np.ndarray, colors: np.ndarray | None,
                  radii, clustering: float = 0.0, angle_threshold: float | None = None,
                  fill_holes: float | None = None) -> SurfaceMesh:
    """Open3D's ball pivoting with the radii given, around which the two parameters of the
    papers that Open3D lacks are built: ``clustering`` (percent of the smallest radius) merges
    closer points first (cluster_points), and ``angle_threshold`` (degrees) rejects triangles
    that bend away from their neighbours (angle_outliers). ``fill_holes``: holes whose border
    is shorter than this are closed (Open3D's hole filling)."""
    o3d = import_open3d("--method bpa")

    if len(xyz) < 3:
        raise ChunkError(f"ball pivoting needs at least 3 points, got {len(xyz)}")
    radii = sorted(float(r) for r in radii)
    if clustering > 0:
        xyz, normals, colors = cluster_points(xyz, normals, colors, clustering / 100 * radii[0])
    origin = xyz.min(axis=0)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(xyz - origin)
    pcd.normals = o3d.utility.Vector3dVector(normals)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(
            pcd, o3d.utility.DoubleVector(radii))
    triangles = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if len(vertices) != len(xyz):
        raise ChunkError("ball pivoting returned a different vertex set than its input")
    if angle_threshold is not None and len(triangles):
        triangles = triangles[~angle_outliers(vertices, triangles, angle_threshold)]
    if fill_holes and len(triangles):
        vertices, triangles, colors = _fill_holes(vertices, triangles, colors, fill_holes)
    return SurfaceMesh(vertices + origin, triangles, colors, None)


def _fill_holes(vertices, triangles, colors, size: float):
    """Open3D's (tensor) hole filling; new vertices, if any, get the nearest vertex's colour."""
    o3d = import_open3d("--fill-holes")

    t = o3d.t.geometry.TriangleMesh()
    t.vertex.positions = o3d.core.Tensor(vertices)
    t.triangle.indices = o3d.core.Tensor(triangles)
    filled = t.fill_holes(hole_size=float(size))
    new_vertices = filled.vertex.positions.numpy().astype(np.float64)
    new_triangles = filled.triangle.indices.numpy().astype(np.int64)
    if colors is not None and len(new_vertices) != len(vertices):
        _, nearest = cKDTree(vertices).query(new_vertices)
        colors = colors[nearest]
    return new_vertices, new_triangles, colors


# ---- alpha shapes --------------------------------------------------------------------------------

ALPHA_SPACINGS = 3.0  # automatic alpha, in median point spacings


def alpha_shape(xyz: np.ndarray, colors: np.ndarray | None, alpha: float) -> SurfaceMesh:
    """Open3D's alpha shape (boundary of the Delaunay tetrahedra whose circumradius is below
    ``alpha``). Its vertices are input points; their colours are looked up by position."""
    if len(xyz) < 4:
        raise ChunkError(f"alpha shapes need at least 4 points, got {len(xyz)}")
    origin = xyz.min(axis=0)
    local = xyz - origin
    if np.linalg.matrix_rank(local[:: max(1, len(local) // 10_000)] - local.mean(axis=0),
                             tol=1e-9 * max(float(np.ptp(local)), 1e-300)) < 3:
        raise ChunkError("alpha shapes need points that span three dimensions (these are "
                         "coplanar or collinear)")
    # Qhull is slow on exactly coplanar input (a synthetic or quantised flat roof: minutes for
    # 50k points) and refuses exactly cospherical input; like its 'QJ' option, the points are
    # joggled by 1e-3 of their spacing, deterministically, and the vertices snapped back below
    spacing = cloud_spacing(local, dims=3) or 1e-9 * float(np.ptp(local))
    jitter = np.random.default_rng(0).uniform(-1, 1, local.shape) * 1e-3 * spacing
    try:
        mesh = _open3d_alpha(local + jitter, alpha)
    except RuntimeError as exc:
        raise ChunkError(f"alpha shape failed (Qhull): {str(exc).splitlines()[0]}") from exc
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    triangles = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    # vertices are input points, joggled: snap back to them exactly
    _, nearest = cKDTree(local).query(vertices) if len(vertices) else (None, np.zeros(0, int))
    vertices = local[nearest]
    out_colors = colors[nearest] if colors is not None else None
    return SurfaceMesh(vertices + origin, triangles, out_colors, None)


def _open3d_alpha(local: np.ndarray, alpha: float):
    o3d = import_open3d("--method alpha")

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(local)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        return o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(pcd, float(alpha))
