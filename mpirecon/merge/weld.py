"""Welding the seams: border vertices of neighbouring chunks that the zipper joined and that lie
within the weld tolerance of each other become one vertex of the output.

The two sides of a seam are two Poisson surfaces cut by the same plane; where they agree, their
polyline vertices nearly coincide (median a few millimetres apart on the example). A strip
triangle between two such vertices would be a sliver; welding them instead makes the seam one
surface with shared vertices, and the strip triangles that collapse are dropped. Where the sides
are farther apart than the tolerance, the strip triangles stay and join them.

The rule is exact and documented: two vertices are welded when a strip edge joins them and
their distance is at most ``tolerance`` (default a tenth of the lattice cell); the weld keeps
the position of the vertex in the lower-numbered chunk, so a welded vertex moves by at most the
tolerance. Welding never merges two vertices of one chunk (that would collapse the chunk's own
triangles), and strip triangles that would make an edge non-manifold after welding are dropped.

Pure Python on rank 0, over the seam polylines and strips only (O(seam length) data).
"""

from __future__ import annotations

import numpy as np

from ..geometry.borders import SIDE_AXIS, SeamCurves
from ..geometry.grid import column_lines
from .seams import strip_edge_uses

Vertex = tuple[int, int]  # (chunk id, local vertex index)

WELD_FRACTION = 0.1  # default weld tolerance, as a fraction of the lattice cell


def seam_positions(curves: dict[int, dict[str, SeamCurves]]) -> dict[Vertex, np.ndarray]:
    """Position of every vertex on every chunk's seam polylines."""
    positions: dict[Vertex, np.ndarray] = {}
    for sides in curves.values():
        for seam in sides.values():
            positions.update(seam.positions())
    return positions


def weld_candidates(strips, positions, tolerance: float) -> list[tuple[float, Vertex, Vertex]]:
    """Strip edges between two chunks no longer than ``tolerance``, shortest first."""
    seen, out = set(), []
    for tri in strips:
        for u, v in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            if u[0] == v[0] or (v, u) in seen or (u, v) in seen:
                continue
            seen.add((u, v))
            d = float(np.linalg.norm(positions[u] - positions[v]))
            if d <= tolerance:
                out.append((d, u, v))
    out.sort()
    return out


def plan_welds(candidates) -> dict[Vertex, Vertex]:
    """Vertex -> the vertex it is welded onto (only for vertices that are welded away).

    Greedy, shortest edge first; a group of welded vertices holds at most one vertex per chunk
    (four at a grid corner). Each group's representative is its lowest (chunk, index)."""
    group: dict[Vertex, Vertex] = {}      # vertex -> representative
    members: dict[Vertex, list[Vertex]] = {}
    for _, u, v in candidates:
        ru, rv = group.get(u, u), group.get(v, v)
        if ru == rv:
            continue
        mu, mv = members.get(ru, [ru]), members.get(rv, [rv])
        if {c for c, _ in mu} & {c for c, _ in mv}:
            continue
        rep = min(ru, rv)
        joined = mu + mv
        members.pop(ru, None)
        members.pop(rv, None)
        members[rep] = joined
        for w in joined:
            group[w] = rep
    return {w: r for w, r in group.items() if w != r}


def border_edge_uses(curves, reps: dict[Vertex, Vertex], folds=()) -> dict:
    """How many chunk triangles use each seam border edge, after welding: a border edge of A
    welded onto one of B's is used by a triangle of each. ``folds``: edges between seam
    vertices that two triangles of their chunk use (chunk.seam_folds), as vertex pairs."""
    uses: dict = {}
    for p, q in folds:
        u, v = reps.get(p, p), reps.get(q, q)
        if u != v:
            key = (u, v) if u < v else (v, u)
            uses[key] = uses.get(key, 0) + 2
    for sides in curves.values():
        for seam in sides.values():
            for chain in seam.chains:
                for p, q in zip(chain[:-1].tolist(), chain[1:].tolist()):
                    u = reps.get((seam.chunk, p), (seam.chunk, p))
                    v = reps.get((seam.chunk, q), (seam.chunk, q))
                    if u != v:
                        key = (u, v) if u < v else (v, u)
                        uses[key] = uses.get(key, 0) + 1
    return uses


def apply_welds(strips, reps: dict[Vertex, Vertex], taken: dict) -> list[tuple]:
    """The strip triangles on the welded vertices: collapsed ones dropped, duplicates dropped,
    and none that would give an edge a third triangle (``taken``: uses by chunk triangles)."""
    uses = dict(taken)
    kept, seen = [], set()
    for tri in strips:
        t = tuple(reps.get(v, v) for v in tri)
        if t[0] == t[1] or t[1] == t[2] or t[0] == t[2]:
            continue
        key = frozenset(t)
        if key in seen:
            continue
        edges = [(a, b) if a < b else (b, a) for a, b in ((t[0], t[1]), (t[1], t[2]),
                                                         (t[2], t[0]))]
        if any(uses.get(e, 0) >= 2 for e in edges):
            continue
        seen.add(key)
        kept.append(t)
        for e in edges:
            uses[e] = uses.get(e, 0) + 1
    return kept


def left_open(rows: list[dict], curves, reps: dict[Vertex, Vertex], strips,
              border_uses: dict) -> None:
    """Adds to each seam row what stays open on its plane after zipping and welding:
    ``open_border_edges`` (the chunks' border edges on the plane that no strip closes: where
    one side has surface the other lacks, or the two are too far apart) and
    ``open_strip_edges`` (strip edges used once: where a strip ends, at a hole that crosses
    the seam). ``border_uses``: border_edge_uses(curves, reps, folds)."""
    def key(u, v):
        return (u, v) if u < v else (v, u)

    strip_uses = strip_edge_uses(strips)
    rows_of: dict[Vertex, list[int]] = {}  # the seams a (welded) vertex lies on
    for r, row in enumerate(rows):
        axis = 0 if row["axis"] == "x" else 1
        row["open_border_edges"] = row["open_strip_edges"] = 0
        for cid in row["chunks"]:
            for side, seam in curves.get(cid, {}).items():
                if SIDE_AXIS[side] != axis or seam.value != row["at"]:
                    continue
                for chain in seam.chains:
                    ends = [reps.get((cid, v), (cid, v)) for v in chain.tolist()]
                    for w in set(ends):
                        rows_of.setdefault(w, []).append(r)
                    row["open_border_edges"] += sum(
                        u != v and border_uses.get(key(u, v), 0) + strip_uses.get(key(u, v), 0)
                        == 1 for u, v in zip(ends[:-1], ends[1:]))
    for (u, v), n in strip_uses.items():
        if n == 1 and (u, v) not in border_uses:  # a strip end: the first seam it lies on
            on_both = [r for r in rows_of.get(u, []) if r in rows_of.get(v, [])]
            if on_both:
                rows[on_both[0]]["open_strip_edges"] += 1


def shared_vertex_reps(shared: dict) -> dict:
    """Rank 0: for chunks cut from one mesh, ``shared[chunk] = (local indices, indices in the
    mesh)`` of their vertices that other chunks may use too; returns the welds (chunk, local)
    -> (chunk, local): each vertex of the mesh that several chunks hold becomes the one of
    the lowest chunk. Exact: the same vertex of the same mesh, no tolerance."""
    rows = [(np.full(len(local), cid, np.int64), np.asarray(local, np.int64),
             np.asarray(ids, np.int64)) for cid, (local, ids) in shared.items() if len(local)]
    if not rows:
        return {}
    cids, locals_, ids = (np.concatenate(col) for col in zip(*rows))
    order = np.lexsort((cids, ids))
    cids, locals_, ids = cids[order], locals_[order], ids[order]
    first = np.r_[True, ids[1:] != ids[:-1]]
    rep = np.maximum.accumulate(np.where(first, np.arange(len(ids)), 0))
    welded = np.flatnonzero(~first)
    return {(int(cids[k]), int(locals_[k])): (int(cids[rep[k]]), int(locals_[rep[k]]))
            for k in welded}


def shared_seam_rows(reps: dict, nx: int, lines) -> list[dict]:
    """Rank 0: the seam rows of chunks cut from one mesh (shared_vertex_reps' welds): per pair
    of chunks that share vertices, how many were made one, and on which seam (axis "x" or
    "y" and where; "corner" for chunks that touch at a point). Nothing was apart before the
    weld (the same vertex of the same mesh), so the largest gap is 0 by construction."""
    pairs: dict[tuple[int, int], int] = {}
    for (cid, _), (rep, _) in reps.items():
        key = (min(cid, rep), max(cid, rep))
        pairs[key] = pairs.get(key, 0) + 1
    xs, ys = lines
    rows = []
    for (a, b), count in sorted(pairs.items()):
        (ia, ja), (ib, jb) = divmod(a, nx)[::-1], divmod(b, nx)[::-1]  # (ix, iy) of each
        axis, at = "corner", None
        if abs(ia - ib) == 1 and (ja == jb or np.asarray(ys).ndim == 2):
            axis, at = "x", float(xs[max(ia, ib)])
        elif ia == ib and abs(ja - jb) == 1:
            axis, at = "y", float(column_lines(ys, ia)[max(ja, jb)])
        rows.append({"chunks": [a, b], "axis": axis, "at": at, "welded_vertices": count,
                     "largest_gap": 0.0, "strip_triangles": 0,
                     "closed_by": "one solve: the chunks hold the same vertices"})
    return rows
