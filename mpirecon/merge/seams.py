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

from ..geometry.arrays import distinct
from ..geometry.borders import SeamCurves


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
        for k, chain in enumerate(side.chains):
            chunk = side.chunk_of(k)
            result.unmatched_vertices += sum((chunk, int(v)) not in in_strips for v in chain)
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
    chains, coords, owners = [], [], []
    for k, (chain, xy) in enumerate(zip(side.chains, side.coords)):
        chunk = side.chunk_of(k)
        open_edge = [((chunk, int(chain[i])), (chunk, int(chain[i + 1]))) not in used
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
            owners.append(chunk)
            i = j
    return SeamCurves(side.chunk, side.side, chains, coords, side.value, owners)


def _zip_pass(a: SeamCurves, b: SeamCurves, tolerance: float) -> SeamResult:
    """Each B polyline is split into runs of vertices that lie within ``tolerance`` of the
    same A polyline; each run is zipped to the stretch of A it projects onto. Closed polylines
    (an object cut through by the plane) are followed round their loop."""
    result = SeamResult(triangles=[])
    a_chains = [(c, xy, a.chunk_of(k)) for k, (c, xy) in enumerate(zip(a.chains, a.coords))
                if len(c) >= 2]
    b_chains = [(c, xy, b.chunk_of(k)) for k, (c, xy) in enumerate(zip(b.chains, b.coords))
                if len(c) >= 2]
    if not a_chains or not b_chains:
        return result
    a_xy = np.concatenate([xy for _, xy, _ in a_chains])
    a_chain_of = np.concatenate([np.full(len(c), k) for k, (c, _, _) in enumerate(a_chains)])
    a_pos_of = np.concatenate([np.arange(len(c)) for c, _, _ in a_chains])
    tree = cKDTree(a_xy)
    gaps = []
    taken: dict[int, list] = {}  # per A polyline, the stretches zipped so far
    for b_idx, b_xy, b_chunk in b_chains:
        _, nearest = tree.query(b_xy, k=1)
        chain_id = a_chain_of[nearest]
        s = np.empty(len(b_idx))
        dist = np.empty(len(b_idx))
        for k in distinct(chain_id).tolist():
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
            a_idx, _, a_chunk = a_chains[k]
            loop_len = len(a_idx) - 1 if _is_loop(a_idx) else 0
            run_s = _unwrap(s[run], loop_len)
            result.triangles.extend(
                _zip_run(a_chunk, a_idx, run_s, b_chunk, b_idx[run], loop_len,
                         taken.setdefault(k, [])))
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


def _clear_of(taken: list, i: int, i_end: int) -> tuple[int, int]:
    """A run's stretch of A, less the one segment at either end that a run before it on the
    same A took: two B polylines ending at one point (a T junction of a k-d split, where the
    far column's row line meets this column line) both reach into the A segment around it."""
    for lo, hi in taken:
        if lo <= i < hi == i + 1 and i + 1 < i_end:
            i = hi
        if lo == i_end - 1 < hi and i < i_end - 1:
            i_end = lo
    return i, i_end


def _zip_run(a_chunk, a_idx, s, b_chunk, b_idx, loop_len=0, taken=None):
    """Merge-walk one A polyline and a run of B vertices placed at positions ``s`` along it.

    Consistently oriented neighbours traverse their shared border in opposite directions, so B
    is walked against its own order when its positions decrease along A. A-steps make
    (A[i+1], A[i], B[j]), B-steps (B[j], B[j+1], A[i]): each uses its boundary edge against
    the chunk's own direction, and consecutive triangles share their diagonal. On a closed A
    loop, positions run past its end and wrap (``loop_len`` edges). ``taken``: the stretches
    of this (open) A polyline that runs before this one zipped (see _clear_of); extended.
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
        if taken is not None:
            i, i_end = _clear_of(taken, i, i_end)
            taken.append((i, i_end))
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


class StripIndex:
    """The strip triangles around each vertex, so a corner's hole is found without a pass
    over every strip of the grid."""

    def __init__(self, triangles=()):
        self.by_vertex: dict = {}
        self.add(triangles)

    def add(self, triangles) -> None:
        for tri in triangles:
            for v in tri:
                self.by_vertex.setdefault(v, []).append(tri)

    def around(self, vertices) -> set:
        return {tri for v in vertices for tri in self.by_vertex.get(v, ())}


def _index(strips) -> StripIndex:
    return strips if isinstance(strips, StripIndex) else StripIndex(strips)


def _edges_among(triangles, vertices: set) -> set:
    return {(u, v) for tri in triangles
            for u, v in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))
            if u in vertices and v in vertices}


def fill_corner_holes(strips, corner_vertices: set) -> list[tuple]:
    """Triangles closing the small polygon left where the strips of the four seams around an
    interior grid corner end. ``corner_vertices`` are the (chunk, index) vertices lying exactly
    on that corner's vertical line; the open strip edges between them form the hole.
    ``strips``: the strip triangles, or a StripIndex of them."""
    return _close_loops(_edges_among(_index(strips).around(corner_vertices), corner_vertices))


def fill_junction_holes(strips, corner_vertices: set, border: "BorderEdges") -> list[tuple]:
    """Triangles closing a small hole at a junction whose rim also runs along a chunk's own
    border: at a T junction of a k-d split (one column's row line ending on the column line
    between two chunks of the other column) the strips of the column seam end on either side
    of the row line, and the hole is the two ends of the row seam's strip, the two column
    strips' last edges and the edge of the far chunk's border between them. Looks at the
    corner's vertices and two rings of their neighbours (by strips and by border edges);
    holes of up to 16 edges."""
    index = _index(strips)
    near = set(corner_vertices)
    for _ in range(2):
        ring = set(near)
        for tri in index.around(ring):
            near.update(tri)
        for v in ring:
            near.update(border.neighbours.get(v, ()))
    directed = _edges_among(index.around(near), near)
    directed.update((u, v) for u in near for v in border.next.get(u, ()) if v in near)
    return _close_loops(directed)


@dataclass
class BorderEdges:
    """Every chunk's directed border edges on its seam planes, (chunk, vertex) pairs, in the
    chunk's own direction (``next``), and each vertex's border neighbours either way."""

    next: dict
    neighbours: dict

    @classmethod
    def of(cls, curves) -> "BorderEdges":
        """From the seam polylines, ``curves[chunk][side]``."""
        nxt: dict = {}
        nbrs: dict = {}
        for cid, sides in curves.items():
            for side in sides.values():
                for chain in side.chains:
                    c = chain.tolist()
                    for u, v in zip(c[:-1], c[1:]):
                        nxt.setdefault((cid, u), set()).add((cid, v))
                        nbrs.setdefault((cid, u), set()).add((cid, v))
                        nbrs.setdefault((cid, v), set()).add((cid, u))
        return cls(nxt, nbrs)


def _close_loops(directed: set) -> list[tuple]:
    """Fans over every short loop of open edges (present one way only) in ``directed``,
    oriented against the loop, so each loop edge gets its second triangle."""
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
        fills += _fan(loop, directed)
    return fills


def _fan(loop: list, existing: set) -> list[tuple]:
    """A fan over the loop, oriented against it, from the first apex whose diagonals are not
    edges already (a diagonal along an existing edge would give it a third triangle)."""
    n = len(loop)
    for r in range(n):
        ring = loop[r:] + loop[:r]
        if all((ring[0], ring[k]) not in existing and (ring[k], ring[0]) not in existing
               for k in range(2, n - 1)):
            return [(ring[0], ring[k + 1], ring[k]) for k in range(1, n - 1)]
    return []
