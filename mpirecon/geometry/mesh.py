"""Triangle-mesh operations on numpy arrays: masking, cropping to a box, merging, vertex
normals, PLY output."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import sums_by_index
from .grid import Box


@dataclass
class Mesh:
    vertices: np.ndarray              # (V, 3) float64
    triangles: np.ndarray             # (F, 3) int64
    colors: np.ndarray | None = None  # (V, 3) uint8
    normals: np.ndarray | None = None  # (V, 3) float32, unit length
    classes: np.ndarray | None = None  # (V,) uint8: the LiDAR class (surface/classes.py)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @staticmethod
    def empty(with_colors: bool = False) -> "Mesh":
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64),
                    np.zeros((0, 3), dtype=np.uint8) if with_colors else None,
                    np.zeros((0, 3), dtype=np.float32))


def loaded(mesh) -> Mesh:
    """The mesh itself, or the one that a holder of a mesh waiting elsewhere (on disk:
    run/held.py) loads."""
    return mesh if isinstance(mesh, Mesh) else mesh.load()


def keep_triangles(mesh: Mesh, keep: np.ndarray) -> Mesh:
    """The mesh with only the triangles where ``keep`` is true, and only the vertices they use
    (renumbered, in their original order)."""
    triangles = mesh.triangles[keep]
    used, new_index = used_vertices(mesh.n_vertices, triangles)
    colors = mesh.colors[used] if mesh.colors is not None else None
    normals = mesh.normals[used] if mesh.normals is not None else None
    classes = mesh.classes[used] if mesh.classes is not None else None
    return Mesh(mesh.vertices[used], new_index[triangles].astype(np.int64), colors, normals,
                classes)


def used_vertices(n_vertices: int, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which of ``n_vertices`` the triangles use, and each one's index among those (in the
    original order)."""
    used = np.zeros(n_vertices, dtype=bool)
    used[np.asarray(triangles).ravel()] = True
    return used, np.cumsum(used) - 1


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = vertices[triangles]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted mean of the normals of the triangles around each vertex (the triangles'
    winding gives the side), as unit float32 vectors; (0, 0, 1) where no triangle has area."""
    normals = np.zeros((len(vertices), 3))
    if len(triangles):
        p = vertices[triangles]
        # from edge vectors: products of raw Montpellier coordinates would cancel digits
        face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # length = 2 x area
        # each triangle's corners in turn (first corners, then second, then third)
        normals = sums_by_index(np.asarray(triangles).T, np.concatenate([face] * 3),
                                len(vertices))
    length = np.linalg.norm(normals, axis=1)
    flat = length == 0
    normals[flat] = (0.0, 0.0, 1.0)
    length[flat] = 1.0
    return (normals / length[:, None]).astype(np.float32)


def drop_vertices(mesh: Mesh, keep_vertex: np.ndarray) -> Mesh:
    """Remove the vertices where ``keep_vertex`` is false and every triangle that uses one."""
    keep = keep_vertex[mesh.triangles].all(axis=1) if mesh.n_triangles else np.zeros(0, bool)
    return keep_triangles(mesh, keep)


def crop_to_box(mesh: Mesh, box: Box) -> Mesh:
    """Keep the triangles whose centroid lies in the box (half-open like the box itself), so
    that the core boxes of a grid give every triangle of a shared surface to exactly one chunk."""
    if mesh.n_triangles == 0:
        return keep_triangles(mesh, np.zeros(0, dtype=bool))
    centroid = mesh.vertices[mesh.triangles].mean(axis=1)
    return keep_triangles(mesh, box.contains(centroid[:, 0], centroid[:, 1]))


def concatenate(meshes: list[Mesh]) -> Mesh:
    """One mesh from many: vertex indices of each part are shifted past the earlier parts."""
    if not meshes:
        return Mesh.empty()
    with_colors = all(m.colors is not None for m in meshes)
    with_normals = all(m.normals is not None for m in meshes)
    with_classes = all(m.classes is not None for m in meshes)
    shifts = np.cumsum([0] + [m.n_vertices for m in meshes[:-1]])
    return Mesh(np.concatenate([m.vertices for m in meshes]).reshape(-1, 3),
                np.concatenate([m.triangles + s for m, s in zip(meshes, shifts)])
                .reshape(-1, 3).astype(np.int64),
                np.concatenate([m.colors for m in meshes]).reshape(-1, 3)
                if with_colors else None,
                np.concatenate([m.normals for m in meshes]).reshape(-1, 3)
                if with_normals else None,
                np.concatenate([m.classes for m in meshes]) if with_classes else None)


# ---- binary PLY --------------------------------------------------------------------------------


