"""Distances from points to a mesh (exact point-to-triangle, numpy and a k-d tree), mesh to
mesh, and the evaluation figures of a mesh against the points it was made from.

The nearest triangle of each point is searched among the triangles whose centroids are nearest
to it, with a bound that makes the answer exact: a triangle whose centroid lies at distance d
from the point, and whose vertices lie within r of its centroid, is at least d - r away. The
triangles are grouped by r (a factor of two per group), so that a few large triangles (a
decimated level of detail, the long thin ones of a data gap) do not widen the search for all
the small ones."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .mesh import Mesh
from .topology import boundary_edges, non_manifold_edge_count

BINS = 64  # histogram bins per octave of triangle size: how finely groups start
PAIRS = 1 << 15  # point-triangle pairs per step: temporaries that stay in cache (4x faster than 4M)


def point_to_mesh_distances(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Exact distance from each point to the nearest triangle, computed in float64 relative
    to the mesh's minimum corner (inf for every point when the mesh has no triangles)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if mesh.n_triangles == 0:
        return np.full(len(points), np.inf)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    origin = vertices.min(axis=0)
    corners = (vertices - origin)[mesh.triangles]
    # in the order of a k-d tree's leaves: neighbouring queries walk the same branches
    order = cKDTree(points).indices
    query = points[order] - origin
    centres = corners.sum(axis=1) / 3
    radii = np.sqrt(np.maximum.reduce([_dot(offset, offset) for offset in (
        (corners[:, j, 0] - centres[:, 0], corners[:, j, 1] - centres[:, 1],
         corners[:, j, 2] - centres[:, 2]) for j in range(3))]))
    best = np.full(len(query), np.inf)  # squared distances
    groups = _radius_groups(radii)
    for rows in groups:
        if len(groups) == 1:  # the whole mesh: no copy
            _nearest_in_group(query, corners, centres, float(radii.max()), best)
        else:
            _nearest_in_group(query, corners[rows], centres[rows], float(radii[rows].max()),
                              best)
    out = np.empty(len(points))
    out[order] = np.sqrt(best)
    return out


def _radius_groups(radii: np.ndarray) -> list[np.ndarray]:
    """The triangles' rows grouped by bounding radius, each group's largest less than twice
    its smallest (all those below a quarter of the median counted as a quarter of it): greedy
    over a histogram of log2(radius), BINS per octave, so that no fixed boundary splits the
    many triangles of one size."""
    floor = max(float(np.median(radii)) / 4, float(radii.max()) * 1e-9, 1e-300)
    bins = np.floor(np.log2(np.maximum(radii, floor) / floor) * BINS).astype(np.int64)
    counts = np.bincount(bins)
    group_of_bin = np.empty(len(counts), dtype=np.int64)
    group, start = 0, 0
    while start < len(counts):
        group_of_bin[start:start + BINS] = group
        start += BINS
        while start < len(counts) and counts[start] == 0:  # the next group starts filled
            group_of_bin[start] = group
            start += 1
        group += 1
    labels = group_of_bin[bins]
    order = np.argsort(labels, kind="stable")
    return [rows for rows in np.split(order, np.cumsum(np.bincount(labels))[:-1]) if len(rows)]


def _nearest_in_group(query, corners, centres, radius: float, best: np.ndarray) -> None:
    """Lower ``best`` (squared distances) to the nearest of these triangles (centroids within
    ``radius`` of their vertices), exactly: each point's k nearest centroids, k growing until
    the k-th lies beyond its best distance plus the radius."""
    tree = cKDTree(centres, balanced_tree=False, compact_nodes=False)
    size = len(centres)
    pending = np.arange(len(query))
    k = min(16, size)
    while len(pending):
        step = max(1, PAIRS // k)
        unresolved = []
        for start in range(0, len(pending), step):
            rows = pending[start:start + step]
            dist, near = tree.query(query[rows], k=k)
            dist, near = dist.reshape(len(rows), k), near.reshape(len(rows), k)
            d2 = point_triangle_sq(np.repeat(query[rows], k, axis=0), corners[near.ravel()])
            best[rows] = np.minimum(best[rows], d2.reshape(len(rows), k).min(axis=1))
            if k < size:  # a centroid beyond the k-th might still hold a nearer triangle
                unresolved.append(rows[dist[:, -1] < np.sqrt(best[rows]) + radius])
        pending = np.concatenate(unresolved) if unresolved else pending[:0]
        k = min(4 * k, size)


def point_triangle_sq(p: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Squared distance from each point of ``p`` (m, 3) to the triangle of its row of
    ``triangles`` (m, 3 corners, 3): to its plane where the point projects inside it, else to
    the nearest of its edges (so degenerate triangles, with no inside, are measured to their
    segments). Column by column: numpy's sums over a row of three are slow."""
    px, py, pz = p.T
    (ax, bx, cx), (ay, by, cy), (az, bz, cz) = np.moveaxis(triangles, 2, 0).transpose(0, 2, 1)
    ab, bc, ca = (bx - ax, by - ay, bz - az), (cx - bx, cy - by, cz - bz), \
        (ax - cx, ay - cy, az - cz)
    ap, bp, cp = (px - ax, py - ay, pz - az), (px - bx, py - by, pz - bz), \
        (px - cx, py - cy, pz - cz)
    normal = _cross(ab, (-ca[0], -ca[1], -ca[2]))
    nn = _dot(normal, normal)
    inside = ((nn > 0) & (_dot(_cross(ab, ap), normal) >= 0)
              & (_dot(_cross(bc, bp), normal) >= 0) & (_dot(_cross(ca, cp), normal) >= 0))
    plane = _dot(ap, normal) ** 2 / np.where(nn > 0, nn, 1.0)
    edges = np.minimum(np.minimum(_segment_sq(ap, ab), _segment_sq(bp, bc)), _segment_sq(cp, ca))
    return np.where(inside, plane, edges)


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _segment_sq(offset, edge) -> np.ndarray:
    """Squared distance from the points at ``offset`` from each segment's start to the
    segment ``edge`` long (both as three columns)."""
    length = _dot(edge, edge)
    t = np.clip(_dot(offset, edge) / np.where(length > 0, length, 1.0), 0.0, 1.0)
    return ((offset[0] - t * edge[0]) ** 2 + (offset[1] - t * edge[1]) ** 2
            + (offset[2] - t * edge[2]) ** 2)


def sample_rows(n: int, sample: int) -> np.ndarray:
    """A deterministic, evenly spread subsample of row indices."""
    if n <= sample:
        return np.arange(n)
    return np.linspace(0, n - 1, sample).astype(np.int64)


def mesh_to_mesh(a: Mesh, b: Mesh, sample: int = 200_000) -> np.ndarray:
    """Distances from an even sample of a's vertices to mesh b."""
    rows = sample_rows(a.n_vertices, sample)
    return point_to_mesh_distances(b, a.vertices[rows])


def evaluate(mesh: Mesh, points: np.ndarray, sample: int = 200_000) -> dict:
    rows = sample_rows(len(points), sample)
    dist = point_to_mesh_distances(mesh, points[rows])
    return {"vertices": mesh.n_vertices, "triangles": mesh.n_triangles,
            "points_sampled": int(len(rows)),
            "distance_mean": float(np.mean(dist)), "distance_p50": float(np.median(dist)),
            "distance_p95": float(np.quantile(dist, 0.95)), "distance_max": float(dist.max()),
            "boundary_edges": int(len(boundary_edges(mesh))),
            "non_manifold_edges": non_manifold_edge_count(mesh)}
