"""Closing the seams between neighbouring chunks: boundary polylines on the shared plane, and
a strip of triangles that zips them together.

Both chunks of a seam are clipped exactly at the shared plane (clip.py), so each one's border
there is a set of polylines lying in that plane: the two Poisson surfaces cut by it. They are
close (both fit the same points in the overlap) but not equal. The zipper walks each pair of
matched polylines together, ordered by the position of each vertex along the first one, and
adds one triangle per boundary edge of either side; consecutive strip triangles share their
diagonals, so the seam leaves no open edge wherever both sides have surface.

Everything here is pure numpy on one seam at a time; rank 0 runs it on the small polyline
data gathered from the ranks (a chunk's seam polylines are O(perimeter / cell) vertices).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .mesh import Mesh

SIDE_AXIS = {"xmin": 0, "xmax": 0, "ymin": 1, "ymax": 1}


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


@dataclass
class SeamCurves:
    """One chunk's border on one side: polylines of local vertex indices and their (t, z)
    coordinates in the plane (t: the horizontal coordinate along the seam)."""

    chunk: int
    side: str
    chains: list[np.ndarray]
    coords: list[np.ndarray]   # per chain, (len, 2) float64
    value: float = 0.0         # where the plane is, on the side's axis

    def positions(self) -> dict[tuple[int, int], np.ndarray]:
        """(chunk, local vertex) -> x, y, z of every vertex on these polylines."""
        axis = SIDE_AXIS[self.side]
        out = {}
        for chain, tz in zip(self.chains, self.coords):
            for v, (t, z) in zip(chain.tolist(), tz.tolist()):
                xyz = [0.0, 0.0, z]
                xyz[axis], xyz[1 - axis] = self.value, t
                out[(self.chunk, v)] = np.array(xyz)
        return out


def seam_curves(mesh: Mesh, chunk_id: int, side: str, value: float,
                border: np.ndarray | None = None) -> SeamCurves:
    """The chunk's boundary polylines lying exactly on the plane of ``side`` (at ``value``).
    ``border``: the mesh's directed boundary edges, when the caller already has them."""
    axis = SIDE_AXIS[side]
    along = 1 - axis
    edges = directed_boundary_edges(mesh.triangles) if border is None else border
    if len(edges):
        on_plane = mesh.vertices[:, axis] == value
        edges = edges[on_plane[edges[:, 0]] & on_plane[edges[:, 1]]]
    chains = chains_from_edges(edges)
    coords = [mesh.vertices[c][:, [along, 2]] for c in chains]
    return SeamCurves(chunk_id, side, chains, coords, float(value))


@dataclass
class SeamResult:
    """Strip triangles as (chunk, local vertex) pairs, and figures about the seam."""

    triangles: list[tuple]                 # ((chunk, index), (chunk, index), (chunk, index))
    largest_gap: float = 0.0               # before closing: largest distance between matched
    median_gap: float = 0.0                # polyline vertices of the two sides
    unmatched_vertices: int = 0            # border vertices with no partner within tolerance
    matched_vertices: int = 0


def _project(coords_a: np.ndarray, points: np.ndarray, nearest: np.ndarray):
    """Fractional position along polyline A (vertex i at i) of each point, and its distance to
    A, from its nearest vertex refined onto the two adjacent segments."""
    n = len(coords_a)
    best_s = nearest.astype(np.float64)
    best_d = np.linalg.norm(coords_a[nearest] - points, axis=1)
    for offset in (-1, 0):
        i0 = np.clip(nearest + offset, 0, n - 2)
        p0, p1 = coords_a[i0], coords_a[i0 + 1]
        seg = p1 - p0
        length2 = np.maximum((seg ** 2).sum(axis=1), 1e-30)
        t = np.clip(((points - p0) * seg).sum(axis=1) / length2, 0.0, 1.0)
        d = np.linalg.norm(p0 + t[:, None] * seg - points, axis=1)
        better = d < best_d
        best_s = np.where(better, i0 + t, best_s)
        best_d = np.minimum(best_d, d)
    return best_s, best_d


def _is_loop(chain: np.ndarray) -> bool:
    return len(chain) > 3 and chain[0] == chain[-1]


def zip_seam(a: SeamCurves, b: SeamCurves, tolerance: float) -> SeamResult:
    """Strip triangles joining side ``a`` (the chunk below in x or y) to side ``b``.

    First pass: B's polylines are placed along A's and zipped (see _zip_pass). Stretches of A
    left open (where B's vertices were nearer another piece of A) are then placed along B's
    still-open stretches and zipped in a second pass, the roles swapped."""
    first = _zip_pass(a, b, tolerance)
    used = _strip_edges(first.triangles)
    second = _zip_pass(_open_stretches(b, used), _open_stretches(a, used), tolerance)
    triangles = manifold_subset(first.triangles + second.triangles)
    in_strips = {v for tri in triangles for v in tri}
    result = SeamResult(triangles=triangles,
                        largest_gap=max(first.largest_gap, second.largest_gap),
                        median_gap=first.median_gap,
                        matched_vertices=first.matched_vertices + second.matched_vertices)
    for side in (a, b):
        for chain in side.chains:
            result.unmatched_vertices += sum((side.chunk, int(v)) not in in_strips
                                             for v in chain)
    return result


def manifold_subset(triangles: list[tuple], taken: dict | None = None) -> list[tuple]:
    """The strip triangles, in order, less any that would make an edge non-manifold: a chunk's
    border edge (both ends in one chunk) is already used by one chunk triangle, so it takes at
    most one strip triangle; an edge between two chunks takes at most two. Runs that overlap
    (two pieces of B placed on the same stretch of A) would otherwise fold over each other."""
    uses = {} if taken is None else dict(taken)
    kept = []
    for tri in triangles:
        edges = [tuple(sorted(e)) for e in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))]
        limits = [1 if e[0][0] == e[1][0] else 2 for e in edges]
        if all(uses.get(e, 0) < lim for e, lim in zip(edges, limits)):
            kept.append(tri)
            for e in edges:
                uses[e] = uses.get(e, 0) + 1
    return kept


def strip_edge_uses(triangles) -> dict:
    """How many of these strip triangles use each undirected edge (the ``taken`` of
    manifold_subset)."""
    uses: dict = {}
    for tri in triangles:
        for e in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            key = tuple(sorted(e))
            uses[key] = uses.get(key, 0) + 1
    return uses


def _strip_edges(triangles) -> set:
    edges = set()
    for p, q, r in triangles:
        edges.update({(p, q), (q, p), (q, r), (r, q), (r, p), (p, r)})
    return edges


def _open_stretches(side: SeamCurves, used: set) -> SeamCurves:
    """The parts of a side's polylines whose edges no strip triangle uses yet."""
    chains, coords = [], []
    for chain, xy in zip(side.chains, side.coords):
        open_edge = [((side.chunk, int(chain[i])), (side.chunk, int(chain[i + 1]))) not in used
                     for i in range(len(chain) - 1)]
        i = 0
        while i < len(open_edge):
            if not open_edge[i]:
                i += 1
                continue
            j = i
            while j < len(open_edge) and open_edge[j]:
                j += 1
            chains.append(chain[i:j + 1])
            coords.append(xy[i:j + 1])
            i = j
    return SeamCurves(side.chunk, side.side, chains, coords)


def _zip_pass(a: SeamCurves, b: SeamCurves, tolerance: float) -> SeamResult:
    """Each B polyline is split into runs of vertices that lie within ``tolerance`` of the
    same A polyline; each run is zipped to the stretch of A it projects onto. Closed polylines
    (an object cut through by the plane) are followed round their loop."""
    result = SeamResult(triangles=[])
    a_chains = [(c, xy) for c, xy in zip(a.chains, a.coords) if len(c) >= 2]
    b_chains = [(c, xy) for c, xy in zip(b.chains, b.coords) if len(c) >= 2]
    if not a_chains or not b_chains:
        return result
    a_xy = np.concatenate([xy for _, xy in a_chains])
    a_chain_of = np.concatenate([np.full(len(c), k) for k, (c, _) in enumerate(a_chains)])
    a_pos_of = np.concatenate([np.arange(len(c)) for c, _ in a_chains])
    tree = cKDTree(a_xy)
    gaps = []
    for b_idx, b_xy in b_chains:
        _, nearest = tree.query(b_xy, k=1)
        chain_id = a_chain_of[nearest]
        s = np.empty(len(b_idx))
        dist = np.empty(len(b_idx))
        for k in np.unique(chain_id):
            sel = chain_id == k
            s[sel], dist[sel] = _project(a_chains[k][1], b_xy[sel], a_pos_of[nearest[sel]])
        ok = dist <= tolerance
        gaps.append(dist[ok])
        chain_id = np.where(ok, chain_id, -1)
        order = np.arange(len(b_idx))
        if _is_loop(b_idx):  # start the loop at a change of partner, so no run is cut in two
            changes = np.flatnonzero(np.diff(chain_id[:-1]) != 0)
            if len(changes):
                order = np.concatenate([np.arange(changes[0] + 1, len(b_idx) - 1),
                                        np.arange(0, changes[0] + 1)])
        breaks = np.flatnonzero(np.diff(chain_id[order]) != 0) + 1
        for run in np.split(order, breaks):
            k = chain_id[run[0]]
            if k < 0:
                continue
            a_idx = a_chains[k][0]
            loop_len = len(a_idx) - 1 if _is_loop(a_idx) else 0
            run_s = _unwrap(s[run], loop_len)
            result.triangles.extend(
                _zip_run(a.chunk, a_idx, run_s, b.chunk, b_idx[run], loop_len))
    g = np.concatenate(gaps)
    if len(g):
        result.largest_gap = float(g.max())
        result.median_gap = float(np.median(g))
    result.matched_vertices = int(len(g))
    return result


def _unwrap(s: np.ndarray, loop_len: int) -> np.ndarray:
    """Positions along a closed A loop made continuous (no jump where the loop starts)."""
    if not loop_len or len(s) < 2:
        return s
    steps = np.diff(s)
    steps -= loop_len * np.round(steps / loop_len)
    return np.concatenate([[s[0]], s[0] + np.cumsum(steps)])


def _zip_run(a_chunk, a_idx, s, b_chunk, b_idx, loop_len=0):
    """Merge-walk one A polyline and a run of B vertices placed at positions ``s`` along it.

    Consistently oriented neighbours traverse their shared border in opposite directions, so B
    is walked against its own order when its positions decrease along A. A-steps make
    (A[i+1], A[i], B[j]), B-steps (B[j], B[j+1], A[i]): each uses its boundary edge against
    the chunk's own direction, and consecutive triangles share their diagonal. On a closed A
    loop, positions run past its end and wrap (``loop_len`` edges).
    """
    s, b_idx = _orient_along(s, b_idx)
    s = np.maximum.accumulate(s)
    if loop_len:
        s = np.minimum(s, s[0] + loop_len)
        def at(i):
            return int(a_idx[i % loop_len])
        i = int(np.floor(s[0]))
        i_end = min(int(np.ceil(s[-1])), i + loop_len)  # once round at most
        if b_idx[0] == b_idx[-1] and len(b_idx) > 3:    # B closes too: so must A
            i_end = i + loop_len
            s = s.copy()
            s[-1] = i_end
    else:
        def at(i):
            return int(a_idx[i])
        i, i_end = int(np.floor(s[0])), min(int(np.ceil(s[-1])), len(a_idx) - 1)
    out = []
    j, nb = 0, len(b_idx)
    while i < i_end or j < nb - 1:
        a_step = j == nb - 1 or (i < i_end and i + 1 <= s[j + 1])
        if a_step:
            out.append(((a_chunk, at(i + 1)), (a_chunk, at(i)), (b_chunk, int(b_idx[j]))))
            i += 1
        else:
            out.append(((b_chunk, int(b_idx[j])), (b_chunk, int(b_idx[j + 1])),
                        (a_chunk, at(i))))
            j += 1
    return out


def _orient_along(s: np.ndarray, b_idx: np.ndarray):
    """B's run in the order of increasing position along A (the direction most steps take)."""
    if len(s) >= 2 and np.median(np.diff(s)) < 0:
        return s[::-1], b_idx[::-1]
    return s, b_idx


def fill_corner_holes(strips: list[tuple], corner_vertices: set) -> list[tuple]:
    """Triangles closing the small polygon left where the strips of the four seams around an
    interior grid corner end. ``corner_vertices`` are the (chunk, index) vertices lying exactly
    on that corner's vertical line; the open strip edges between them form the hole."""
    directed = set()
    for tri in strips:
        for u, v in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            if u in corner_vertices and v in corner_vertices:
                directed.add((u, v))
    open_edges = [(u, v) for u, v in directed if (v, u) not in directed]
    nxt: dict = {}
    for u, v in open_edges:
        nxt.setdefault(u, []).append(v)
    fills, seen = [], set()
    for start in sorted(nxt):
        if start in seen or len(nxt[start]) != 1:
            continue
        loop, u = [start], nxt[start][0]
        while u != start and u in nxt and len(nxt[u]) == 1 and u not in seen and len(loop) < 16:
            loop.append(u)
            u = nxt[u][0]
        if u != start or len(loop) < 3:
            continue
        seen.update(loop)
        for k in range(1, len(loop) - 1):  # fan, against the strips' direction
            fills.append((loop[0], loop[k + 1], loop[k]))
    return fills
