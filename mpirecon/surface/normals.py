"""Normal estimation (PCA over k nearest neighbours, over a radius, or both) and orientation
(+z, towards a sensor position, or consistent tangent planes).

kNN is pure numpy/scipy and deterministic; radius and hybrid neighbourhoods use Open3D's
search (a variable number of neighbours per point is slow in numpy)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import ChunkError

BATCH = 200_000  # points per covariance batch: bounds the (batch, k, 3) neighbour array


def estimate_normals(xyz: np.ndarray, k: int = 16, workers: int = 1) -> np.ndarray:
    """Unit normal of the plane fitted (PCA) to each point's k nearest neighbours (itself
    included): the eigenvector of the smallest eigenvalue of the neighbourhood covariance."""
    n = len(xyz)
    if n < 3:
        raise ChunkError(f"need at least 3 points to estimate normals, got {n}")
    k = min(k, n)
    local = xyz - xyz.mean(axis=0)  # centred: covariances of absolute coordinates lose digits
    tree = cKDTree(local)
    normals = np.empty((n, 3), dtype=np.float64)
    for start in range(0, n, BATCH):
        stop = min(n, start + BATCH)
        _, idx = tree.query(local[start:stop], k=k, workers=workers)
        neigh = local[idx]                                  # (b, k, 3)
        centred = neigh - neigh.mean(axis=1, keepdims=True)
        cov = np.matmul(centred.transpose(0, 2, 1), centred)  # batched: 5x einsum's speed
        _, vecs = np.linalg.eigh(cov)                       # ascending eigenvalues
        normals[start:stop] = vecs[:, :, 0]
    return normals


def orient_towards_direction(normals: np.ndarray, direction=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Flip normals that point away from ``direction`` (aerial scans: +z, the sensor's side)."""
    d = np.asarray(direction, dtype=np.float64)
    flip = normals @ d < 0
    out = normals.copy()
    out[flip] *= -1
    return out


def estimate_normals_radius(xyz: np.ndarray, radius: float, max_nn: int | None = None,
                            workers: int = 1) -> np.ndarray:
    """PCA normals over the neighbours within ``radius`` (with ``max_nn``: at most that many of
    them, the nearest: Open3D's hybrid search). Points with fewer than 3 neighbours in the
    radius get their k=max(3, max_nn or 8) nearest neighbours' plane instead."""
    import open3d as o3d

    if len(xyz) < 3:
        raise ChunkError(f"need at least 3 points to estimate normals, got {len(xyz)}")
    local = xyz - xyz.mean(axis=0)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(local)
    param = (o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=int(max_nn))
             if max_nn else o3d.geometry.KDTreeSearchParamRadius(radius=float(radius)))
    pcd.estimate_normals(param, fast_normal_computation=False)
    normals = np.asarray(pcd.normals, dtype=np.float64)
    counts = cKDTree(local).query_ball_point(local, r=radius, return_length=True,
                                             workers=workers)
    sparse = counts < 3
    if sparse.any():  # too few neighbours in the radius: fall back to the nearest ones
        normals[sparse] = estimate_normals(xyz, max(3, max_nn or 8), workers)[sparse]
    return normals


def orient_towards_point(xyz: np.ndarray, normals: np.ndarray, sensor) -> np.ndarray:
    """Flip normals that point away from a sensor or camera position (terrestrial scans,
    photogrammetry with one viewpoint)."""
    to_sensor = np.asarray(sensor, dtype=np.float64) - xyz
    out = normals.copy()
    out[(normals * to_sensor).sum(axis=1) < 0] *= -1
    return out


def orient_consistent_tangent_planes(xyz: np.ndarray, normals: np.ndarray,
                                     k: int = 16) -> np.ndarray:
    """Orientation propagated over a k-nearest-neighbour graph (Hoppe et al.'s consistent
    tangent planes, Open3D's implementation), for closed objects scanned from all sides. The
    propagation fixes orientation only up to one global sign: it is chosen so that most normals
    point away from the centroid (outwards for a closed, roughly star-shaped object)."""
    import open3d as o3d

    if len(xyz) <= k:
        raise ChunkError(f"consistent tangent planes need more than {k} points, got {len(xyz)}")
    local = xyz - xyz.mean(axis=0)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(local)
    pcd.normals = o3d.utility.Vector3dVector(normals)
    pcd.orient_normals_consistent_tangent_plane(int(k))
    out = np.asarray(pcd.normals, dtype=np.float64)
    if (out * local).sum(axis=1).mean() < 0:
        out = -out
    return out
