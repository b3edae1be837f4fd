"""Distances from points to a mesh (exact point-to-triangle, Open3D's raycasting scene), mesh
to mesh, and the evaluation figures of a mesh against the points it was made from."""

from __future__ import annotations

import numpy as np

from .mesh import Mesh
from .topology import boundary_edges, non_manifold_edge_count


def point_to_mesh_distances(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Exact distance from each point to the nearest triangle (Open3D's raycasting scene),
    computed relative to the mesh's minimum corner so float32 keeps millimetres."""
    import open3d as o3d

    if mesh.n_triangles == 0:
        return np.full(len(points), np.inf)
    origin = mesh.vertices.min(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((mesh.vertices - origin).astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    query = o3d.core.Tensor((points - origin).astype(np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64)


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
