"""Where each chunk's vertices and faces go in the merged mesh, after welding.

The merged mesh lists the chunks in chunk-id order, then the seam strips. Rank 0 knows every
chunk's vertex and face counts and the welds, so it computes each chunk's first vertex and first
face (an exclusive scan over the chunks in id order) and which of its vertices are welded away
onto a vertex of a lower-numbered chunk. With that plan the owning rank turns its chunk into its
final part (global vertex indices, welded vertices removed) without seeing any other chunk, and
every writer (streamed PLY, parallel HDF5) places the parts at their offsets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.mesh import Mesh


@dataclass
class PartPlan:
    first_vertex: int
    first_face: int
    vertices: int                # vertices of the part (welded ones removed)
    faces: int
    dropped: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # local, sorted
    targets: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # global


@dataclass
class Layout:
    parts: dict[int, PartPlan]
    strip_faces: np.ndarray      # (S, 3) global vertex indices, written after all chunk faces
    vertices: int
    faces: int

    def global_index(self, chunk: int, local: int) -> int:
        plan = self.parts[chunk]
        return plan.first_vertex + local - int(np.searchsorted(plan.dropped, local))


def plan_layout(sizes: dict[int, tuple[int, int]], reps: dict, strips) -> Layout:
    """``sizes``: chunk -> (vertices, faces) before welding; ``reps``: welded (chunk, local)
    -> (chunk, local) it becomes (always in a lower chunk); ``strips``: (chunk, local) triples."""
    dropped: dict[int, list[int]] = {}
    for (c, i) in reps:
        dropped.setdefault(c, []).append(i)
    parts, v0, f0 = {}, 0, 0
    for cid in sorted(sizes):
        nv, nf = sizes[cid]
        gone = np.array(sorted(dropped.get(cid, [])), dtype=np.int64)
        parts[cid] = PartPlan(v0, f0, nv - len(gone), nf, gone)
        v0 += nv - len(gone)
        f0 += nf
    layout = Layout(parts, np.zeros((0, 3), np.int64), v0, f0 + len(strips))
    for cid, plan in parts.items():
        if len(plan.dropped):
            plan.targets = np.array([layout.global_index(*reps[(cid, int(i))])
                                     for i in plan.dropped], dtype=np.int64)
    layout.strip_faces = np.array([[layout.global_index(*v) for v in tri] for tri in strips],
                                  dtype=np.int64).reshape(-1, 3)
    return layout


def global_indices(n_vertices: int, plan: PartPlan) -> np.ndarray:
    """Global index of each local vertex of the chunk (welded ones: their target's)."""
    keep = np.ones(n_vertices, dtype=bool)
    keep[plan.dropped] = False
    index = np.empty(n_vertices, dtype=np.int64)
    index[keep] = plan.first_vertex + np.arange(int(keep.sum()))
    index[plan.dropped] = plan.targets
    return index


def finalize_part(mesh: Mesh, plan: PartPlan) -> Mesh:
    """The chunk as it appears in the merged mesh: its own vertices less the welded ones, and
    its faces in global vertex indices."""
    keep = np.ones(mesh.n_vertices, dtype=bool)
    keep[plan.dropped] = False
    faces = global_indices(mesh.n_vertices, plan)[mesh.triangles]
    return Mesh(mesh.vertices[keep], faces,
                mesh.colors[keep] if mesh.colors is not None else None,
                mesh.normals[keep] if mesh.normals is not None else None,
                mesh.classes[keep] if mesh.classes is not None else None)
