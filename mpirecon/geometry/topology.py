"""Mesh topology from the triangle array alone: edges and how many triangles use each, the open
(boundary) edges with their direction, and the chains they form.

Pure numpy; everything that asks which edges a mesh has asks here.
"""

from __future__ import annotations

import numpy as np

from .mesh import Mesh


def edge_use_counts(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every undirected edge (sorted vertex pair, shape (E, 2)) and how many triangles use it."""
    if len(triangles) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    edges = np.sort(edges, axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return unique, counts


def boundary_edges(mesh: Mesh) -> np.ndarray:
    """Edges used by exactly one triangle (the borders of holes and of the mesh)."""
    edges, counts = edge_use_counts(mesh.triangles)
    return edges[counts == 1]


def non_manifold_edge_count(mesh: Mesh) -> int:
    _, counts = edge_use_counts(mesh.triangles)
    return int((counts > 2).sum())


def directed_boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """Directed edges (as the triangles traverse them) of the edges used by one triangle."""
    if len(triangles) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return directed[counts[inverse.reshape(-1)] == 1]


def chains_from_edges(edges: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex chains from directed edges. A vertex with more than one edge out or in
    (a non-manifold pinch) ends the chains through it; closed loops come back as one chain whose
    last vertex repeats the first."""
    if len(edges) == 0:
        return []
    out: dict[int, list[int]] = {}
    indeg: dict[int, int] = {}
    for u, v in edges.tolist():
        out.setdefault(u, []).append(v)
        indeg[v] = indeg.get(v, 0) + 1
    def simple_next(u):
        nxt = out.get(u)
        if nxt is None or len(nxt) != 1:
            return None
        v = nxt[0]
        return v if indeg.get(v, 0) == 1 else None
    used: set[tuple[int, int]] = set()
    chains = []
    starts = [u for u in out if indeg.get(u, 0) != 1 or len(out[u]) != 1]
    for u in sorted(starts) + sorted(out):  # open chains first, then what is left: loops
        for v in out[u]:
            if (u, v) in used:
                continue
            chain = [u, v]
            used.add((u, v))
            w = simple_next(v)
            while w is not None and (chain[-1], w) not in used:
                used.add((chain[-1], w))
                chain.append(w)
                w = simple_next(w)
            chains.append(np.array(chain, dtype=np.int64))
    return chains
