"""Mesh topology from the triangle array alone: edges and how many triangles use each, the open
(boundary) edges with their direction, the chains they form, and making a mesh edge-manifold.

Pure numpy; everything that asks which edges a mesh has asks here.
"""

from __future__ import annotations

import numpy as np

from .mesh import Mesh, keep_triangles, triangle_areas


def triangle_edges(triangles: np.ndarray, directed: bool = False) -> np.ndarray:
    """The three edges of every triangle, (3F, 2): edge k of triangle f in row k * F + f, as
    the triangle traverses it (``directed``) or with its two vertices in increasing order."""
    t = np.asarray(triangles).reshape(-1, 3)
    first = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    second = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    if directed:
        return np.stack([first, second], axis=1)
    # min and max of the pair: what np.sort(axis=1) gives, several times faster
    return np.stack([np.minimum(first, second), np.maximum(first, second)], axis=1)


MAX_KEYED_VERTICES = 3_000_000_000  # n^2 still fits in an int64


def edge_keys(edges: np.ndarray, n: int) -> np.ndarray | None:
    """One int64 per edge (a, b) of vertices below ``n`` that sorts as the pairs do
    (a * n + b): sorting one integer array is several times faster than np.unique over rows.
    None where n^2 would not fit in an int64."""
    if n > MAX_KEYED_VERTICES:
        return None
    return edges[:, 0].astype(np.int64) * n + edges[:, 1]


def _unique_edges(edges: np.ndarray, **what):
    """np.unique(edges, axis=0, **what), by their keys where they fit in one integer."""
    n = int(edges.max()) + 1 if len(edges) else 1
    key = edge_keys(edges, n)
    if key is None:
        return np.unique(edges, axis=0, **what)
    got = np.unique(key, **what)
    got = got if isinstance(got, tuple) else (got,)
    unique = np.stack([got[0] // n, got[0] % n], axis=1).astype(edges.dtype, copy=False)
    return (unique, *got[1:])


def edge_use_counts(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every undirected edge (sorted vertex pair, shape (E, 2), in the pairs' order) and how
    many triangles use it."""
    if len(triangles) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    unique, counts = _unique_edges(triangle_edges(triangles), return_counts=True)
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
    directed = triangle_edges(triangles, directed=True)
    key = np.sort(directed, axis=1)
    _, inverse, counts = _unique_edges(key, return_inverse=True, return_counts=True)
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


def edge_manifold(mesh: Mesh) -> tuple[Mesh, int]:
    """The mesh with no edge shared by more than two triangles, and how many triangles went:
    at each such edge (in edge order) its smallest triangles go until two are left. Poisson's
    iso-surface has a few hundred such edges on the example block; they would otherwise be
    counted against the seams and trip up tools that need an edge-manifold mesh."""
    keep = manifold_triangles(mesh.vertices, mesh.triangles)
    if keep.all():
        return mesh, 0
    return keep_triangles(mesh, keep), int((~keep).sum())


def manifold_triangles(vertices: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Which triangles edge_manifold keeps. The decisions depend on the vertices' order only
    through the edges' order, so two meshes cut from one mesh with its vertex order kept
    decide alike about every edge whose triangles both have."""
    if len(t) == 0:
        return np.ones(0, dtype=bool)
    edges = triangle_edges(t)
    key = edge_keys(edges, len(vertices))
    if key is None:  # too many vertices for one integer per pair: their rank among the pairs
        key = np.unique(edges, axis=0, return_inverse=True)[1].reshape(-1)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    crowded = np.flatnonzero(counts > 2)
    keep = np.ones(len(t), dtype=bool)
    if len(crowded) == 0:
        return keep
    owner = np.tile(np.arange(len(t)), 3)
    for g in crowded.tolist():  # in edge order; a removal only lowers other edges' counts
        group = np.array([tri for tri in owner[order[starts[g]:starts[g] + counts[g]]].tolist()
                          if keep[tri]], dtype=np.int64)
        area = triangle_areas(vertices, t[group])
        alive = [int(group[k]) for k in np.lexsort((group, area))]  # smallest first
        for tri in alive[:max(0, len(alive) - 2)]:
            keep[tri] = False
    return keep
