"""Normal estimation (PCA over k nearest neighbours, over a radius, or both) and orientation
(+z, towards a sensor position, or consistent tangent planes), in numpy and scipy's k-d tree:
nothing here needs Open3D, and every result is deterministic.

Each neighbourhood is Open3D's (``estimate_normals`` with KDTreeSearchParamKNN, ...Radius and
...Hybrid: the point itself included) and so is the plane, the eigenvector of the smallest
eigenvalue of the neighbourhood's covariance; benchmarks/normals_benchmark.py measures the
angle between the two on real blocks."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from ..errors import ChunkError
from ..geometry.arrays import sums_by_index

BATCH = 200_000  # points per covariance batch: bounds the (batch, k, 3) neighbour array
RADIUS_PAIRS = 4_000_000  # point-neighbour pairs per batch of a radius search (~0.5 GB)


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
    n = len(xyz)
    if n < 3:
        raise ChunkError(f"need at least 3 points to estimate normals, got {n}")
    local = xyz - xyz.mean(axis=0)
    tree = cKDTree(local)
    if max_nn:
        counts, normals = _hybrid_planes(tree, local, float(radius), min(int(max_nn), n),
                                         workers)
    else:
        counts, normals = _radius_planes(tree, local, float(radius), workers)
    sparse = counts < 3
    if sparse.any():  # too few neighbours in the radius: fall back to the nearest ones
        normals[sparse] = estimate_normals(xyz, max(3, max_nn or 8), workers)[sparse]
    return normals


def _smallest_axis(sums: np.ndarray, squares: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The plane normal of each neighbourhood from its count, the sums of its offsets (b, 3)
    and of their outer products (b, 3, 3): the covariance's eigenvector of least variance."""
    safe = np.maximum(counts, 1).astype(np.float64)
    mean = sums / safe[:, None]
    cov = squares / safe[:, None, None] - mean[:, :, None] * mean[:, None, :]
    return np.linalg.eigh(cov)[1][:, :, 0]


def _hybrid_planes(tree: cKDTree, local: np.ndarray, radius: float, k: int, workers: int):
    """(neighbours, normals) over at most k nearest neighbours within ``radius``."""
    n = len(local)
    counts = np.empty(n, dtype=np.int64)
    normals = np.empty((n, 3), dtype=np.float64)
    step = max(1, BATCH * 16 // k)
    for start in range(0, n, step):
        stop = min(n, start + step)
        dist, idx = tree.query(local[start:stop], k=k, distance_upper_bound=radius,
                               workers=workers)
        dist, idx = dist.reshape(stop - start, k), idx.reshape(stop - start, k)
        found = np.isfinite(dist)
        offsets = np.where(found[:, :, None], local[np.minimum(idx, n - 1)]
                           - local[start:stop, None, :], 0.0)
        counts[start:stop] = found.sum(axis=1)
        normals[start:stop] = _smallest_axis(
            offsets.sum(axis=1), np.matmul(offsets.transpose(0, 2, 1), offsets),
            counts[start:stop])
    return counts, normals


def _radius_planes(tree: cKDTree, local: np.ndarray, radius: float, workers: int):
    """(neighbours, normals) over every neighbour within ``radius``: the pairs of a batch of
    points with the whole cloud, each batch sized so that its pairs stay about RADIUS_PAIRS
    (by the neighbours of an even sample of the points)."""
    n = len(local)
    sample = local[:: max(1, n // 2000)]
    mean_count = float(tree.query_ball_point(sample, radius, return_length=True,
                                             workers=workers).mean())
    step = int(max(1, min(n, RADIUS_PAIRS // max(mean_count, 1.0))))
    counts = np.empty(n, dtype=np.int64)
    normals = np.empty((n, 3), dtype=np.float64)
    for start in range(0, n, step):
        stop = min(n, start + step)
        pairs = cKDTree(local[start:stop]).sparse_distance_matrix(tree, radius,
                                                                  output_type="ndarray")
        row, col = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        offsets = local[col] - local[start + row]
        m = stop - start
        counts[start:stop] = np.bincount(row, minlength=m)
        sums = sums_by_index(row, offsets, m)
        outer = (offsets[:, :, None] * offsets[:, None, :]).reshape(-1, 9)
        squares = sums_by_index(row, outer, m).reshape(m, 3, 3)
        normals[start:stop] = _smallest_axis(sums, squares, counts[start:stop])
    return counts, normals


def orient_towards_point(xyz: np.ndarray, normals: np.ndarray, sensor) -> np.ndarray:
    """Flip normals that point away from a sensor or camera position (terrestrial scans,
    photogrammetry with one viewpoint)."""
    to_sensor = np.asarray(sensor, dtype=np.float64) - xyz
    out = normals.copy()
    out[(normals * to_sensor).sum(axis=1) < 0] *= -1
    return out


def orient_consistent_tangent_planes(xyz: np.ndarray, normals: np.ndarray,
                                     k: int = 16) -> np.ndarray:
    """Orientation propagated over the k-nearest-neighbour graph (Hoppe et al.'s consistent
    tangent planes), for closed objects scanned from all sides: over the graph's minimum
    spanning tree each normal takes the sign that agrees with its parent's. An edge weighs
    how much it bends the normals (Hoppe's 1 - |n_i . n_j|) plus how far it runs along them
    (the mean of |e . n_i| and |e . n_j|, e the unit edge): an edge across a thin part (an
    ear, a wall) joins parallel normals of opposite sides, and Hoppe's weight alone takes it
    first (on the Stanford bunny with k=16: 96.5% of normals right, 99.9% with the second
    term; tests/test_normals.py). The propagation fixes orientation only up to one sign per
    connected part of the graph: it is chosen so that the part's normals point away from the
    cloud's centroid on the whole (outwards for a closed, roughly star-shaped object)."""
    n = len(xyz)
    if n <= k:
        raise ChunkError(f"consistent tangent planes need more than {k} points, got {n}")
    local = xyz - xyz.mean(axis=0)
    _, idx = cKDTree(local).query(local, k=k + 1)
    rows = np.repeat(np.arange(n), k)
    cols = idx[:, 1:].ravel()
    keep = rows != cols  # duplicates may list a point among its own neighbours
    rows, cols = rows[keep], cols[keep]
    bend = 1.0 - np.abs((normals[rows] * normals[cols]).sum(axis=1))
    edge = local[cols] - local[rows]
    edge /= np.maximum(np.linalg.norm(edge, axis=1), 1e-300)[:, None]  # duplicates: 0
    across = 0.5 * (np.abs((edge * normals[rows]).sum(axis=1))
                    + np.abs((edge * normals[cols]).sum(axis=1)))
    # + a tiny weight: sparse graphs drop zero entries, and parallel normals weigh 0
    graph = coo_matrix((bend + across + 1e-12, (rows, cols)), shape=(n, n)).tocsr()
    tree = minimum_spanning_tree(graph.maximum(graph.T))
    parts, label = connected_components(tree, directed=False)
    parent = _parents(tree, label, parts)
    agree = np.where((normals * normals[parent]).sum(axis=1) < 0, -1.0, 1.0)
    out = normals * _path_products(parent, agree)[:, None]
    outward = np.bincount(label, weights=(out * local).sum(axis=1), minlength=parts)
    return out * np.where(outward < 0, -1.0, 1.0)[label][:, None]


def _parents(tree, label: np.ndarray, parts: int) -> np.ndarray:
    """Each point's parent in the spanning forest ``tree``, rooted at the first point of each
    connected part; a root is its own parent."""
    n = tree.shape[0]
    roots = np.unique(label, return_index=True)[1]
    # one search from an extra node joined to every part's root
    edges = tree.tocoo()
    joined = coo_matrix((np.concatenate([edges.data, np.ones(parts)]),
                         (np.concatenate([edges.row, np.full(parts, n)]),
                          np.concatenate([edges.col, roots]))), shape=(n + 1, n + 1)).tocsr()
    _, predecessor = breadth_first_order(joined, n, directed=False, return_predecessors=True)
    parent = predecessor[:n].astype(np.int64)
    parent[roots] = roots
    return parent


def _path_products(parent: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """For each node of a forest, the product of ``sign`` (each node's edge to its parent) over
    the path from it up to its root, by pointer jumping: log2(depth) vectorised steps."""
    up = parent.copy()
    value = sign.copy()
    value[up == np.arange(len(up))] = 1.0  # roots
    while True:
        moving = up != up[up]
        if not moving.any():
            return value
        value, up = np.where(moving, value * value[up], value), np.where(moving, up[up], up)
