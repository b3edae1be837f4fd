"""Mesh quality figures: distances from input points to the mesh, open and non-manifold edges."""

from __future__ import annotations

import numpy as np

from ..geometry.mesh import Mesh
from ..geometry.topology import edge_use_counts


def seam_lines(bbox_xy, nx: int, ny: int) -> np.ndarray:
    """The interior seams of an evenly spaced nx x ny grid (grid.interior_seams rows)."""
    from ..geometry.grid import grid_lines, interior_seams

    return interior_seams(grid_lines(bbox_xy, nx, ny))


def near_seams(points_xy: np.ndarray, seams: np.ndarray, distance: float):
    """True for points within ``distance`` (x-y) of any interior seam (grid.interior_seams:
    axis-aligned segments)."""
    near = np.zeros(len(points_xy), dtype=bool)
    for axis, at, lo, hi in np.asarray(seams, dtype=float).reshape(-1, 4):
        across, along = (0, 1) if axis == 0 else (1, 0)
        near |= ((np.abs(points_xy[:, across] - at) <= distance)
                 & (points_xy[:, along] >= lo - distance)
                 & (points_xy[:, along] <= hi + distance))
    return near


def seam_figures(mesh: Mesh, seams, distance: float = 0.5) -> dict:
    """Open boundary edges in all and near the seam lines, and non-manifold edges."""
    edges, counts = edge_use_counts(mesh.triangles)
    open_edges = edges[counts == 1]
    mid = mesh.vertices[open_edges].mean(axis=1) if len(open_edges) else np.zeros((0, 3))
    return {"triangles": mesh.n_triangles, "vertices": mesh.n_vertices,
            "boundary_edges": int(len(open_edges)),
            "boundary_edges_near_seams": int(near_seams(mid[:, :2], seams, distance).sum()),
            "non_manifold_edges": int((counts > 2).sum())}


# ---- the merged mesh's figures, computed where the chunks are ---------------------------------
#
# The merged mesh is never in one place, so its edge and component figures are put together
# from pieces. An edge with an end off the seam planes belongs to one chunk's triangles only:
# the owning rank counts it. An edge with both ends on seam planes may also be used by the
# neighbour (after welding) or by strip triangles: the owner sends it, in global indices, to
# rank 0, which adds the strips and counts those. Components: each chunk labels its own, and
# rank 0 joins the labels that strips and welds connect.

def part_quality(mesh: Mesh, on_seam: np.ndarray, index: np.ndarray, chunk: int, seams,
                 distance: float = 0.5) -> dict:
    """One chunk's share of the merged mesh's figures. ``mesh``: the chunk before welding
    (local indices); ``on_seam``: its vertices on an interior seam plane; ``index``: global
    index of each local vertex (merge/layout.global_indices)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges, counts = edge_use_counts(mesh.triangles)
    shared = on_seam[edges[:, 0]] & on_seam[edges[:, 1]] if len(edges) else np.zeros(0, bool)
    private_open = edges[~shared & (counts == 1)]
    mid = mesh.vertices[private_open].mean(axis=1)[:, :2] if len(private_open) else np.zeros((0, 2))
    n = mesh.n_vertices
    n_comp, labels = (0, np.zeros(0, np.int64))
    if len(edges):
        graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
        n_comp, labels = connected_components(graph, directed=False)
    seam = np.flatnonzero(on_seam)
    shared_edges = index[edges[shared]]
    return {"chunk": chunk,
            "open": int(len(private_open)),
            "open_near_seams": int(near_seams(mid, seams, distance).sum()),
            "non_manifold": int((counts[~shared] > 2).sum()),
            "shared_edges": np.sort(shared_edges, axis=1),
            "shared_counts": counts[shared],
            "shared_mid": mesh.vertices[edges[shared]].mean(axis=1)[:, :2],
            "components": int(n_comp),
            # seam vertices: global index -> this chunk's component label
            "seam_index": index[seam], "seam_label": labels[seam] if len(labels) else seam}


def merged_quality(pieces: list[dict], strip_faces: np.ndarray, positions: dict, seams,
                   distance: float = 0.5) -> dict:
    """Rank 0: the merged mesh's open, near-seam open and non-manifold edges and connected
    components, from every chunk's part_quality and the strip faces (global indices);
    ``positions``: global vertex index -> x, y, z of the vertices the strips use."""
    uses: dict = {}
    mids: dict = {}
    node_of: dict = {}
    parent: dict = {}

    def find(a):
        while parent.get(a, a) != a:
            parent[a] = parent.get(parent[a], parent[a])
            a = parent[a]
        return a

    unions = 0

    def union(a, b):
        nonlocal unions
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
            unions += 1

    for p in pieces:
        for (u, v), c, m in zip(p["shared_edges"].tolist(), p["shared_counts"].tolist(),
                                p["shared_mid"]):
            uses[(u, v)] = uses.get((u, v), 0) + c
            mids.setdefault((u, v), m)
        for g, label in zip(p["seam_index"].tolist(), p["seam_label"].tolist()):
            node = (p["chunk"], label)
            if g in node_of:  # a welded vertex: the label of the chunk it was welded onto
                union(node_of[g], node)
            else:
                node_of[g] = node
    for tri in strip_faces.tolist():
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            key = (a, b) if a < b else (b, a)
            uses[key] = uses.get(key, 0) + 1
            if key not in mids:
                mids[key] = (positions[a][:2] + positions[b][:2]) / 2
        for a in tri[1:]:
            union(node_of[tri[0]], node_of[a])
    keys = list(uses)
    counts = np.array([uses[k] for k in keys], dtype=np.int64)
    mid = np.array([mids[k] for k in keys]).reshape(-1, 2)
    shared_open = counts == 1
    return {"open_edges": sum(p["open"] for p in pieces) + int(shared_open.sum()),
            "open_edges_near_seams": sum(p["open_near_seams"] for p in pieces)
            + int(near_seams(mid[shared_open], seams, distance).sum()),
            "non_manifold_edges": sum(p["non_manifold"] for p in pieces)
            + int((counts > 2).sum()),
            "components": sum(p["components"] for p in pieces) - unions}
