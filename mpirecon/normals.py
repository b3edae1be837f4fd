"""Normal estimation (kNN + PCA) and orientation. Pure numpy/scipy; deterministic."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import ChunkError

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
        cov = np.einsum("bki,bkj->bij", centred, centred)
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
