"""Planning the seam closing over the whole grid, on rank 0, from the chunks' seam polylines.

Each interior seam is zipped once (the chunk below in x or y is side A, its neighbour side B;
on a column line of a k-d split, all the chunks of each column together); then the small
polygon where seams meet at an interior grid corner is filled.
"""

from __future__ import annotations

import numpy as np

from ..geometry.borders import SeamCurves, join_sides
from ..geometry.grid import column_lines
from .seams import (
    BorderEdges,
    StripIndex,
    fill_corner_holes,
    fill_junction_holes,
    manifold_subset,
    strip_edge_uses,
    zip_seam,
)


def column_seam_groups(left_rows: np.ndarray, right_rows: np.ndarray) -> list[tuple]:
    """The seams on the line between two columns: (left rows, right rows) groups whose row
    ranges overlap, transitively. On a rectilinear grid each group is one pair (iy, iy); in a
    k-d split, where each column has its own rows, a group spans the rows between the lines
    both columns share (often the whole line), and its chunks are zipped as one seam."""
    shared = set(left_rows[1:-1].tolist()) & set(right_rows[1:-1].tolist())
    cuts = sorted(shared)

    def stretch(rows):  # which stretch between shared lines each row lies in
        return np.searchsorted(cuts, 0.5 * (rows[:-1] + rows[1:]))

    left, right = stretch(left_rows), stretch(right_rows)
    return [(np.flatnonzero(left == g).tolist(), np.flatnonzero(right == g).tolist())
            for g in range(len(cuts) + 1)]


def stitch_grid(curves: dict[int, dict[str, SeamCurves]], corners: dict[tuple, set],
                nx: int, ny: int, tolerance: float, lines) -> tuple[list, list[dict]]:
    """Strip triangles (as (chunk, local index) triples) for every interior seam and corner,
    and a figure row per seam. ``curves[chunk][side]`` may be missing for an empty chunk;
    ``lines``: the grid's (xs, ys), ys 2-D for a k-d split."""
    triangles: list[tuple] = []
    rows = []
    xs, ys = lines

    def side_of(cid, side):
        return curves.get(cid, {}).get(side, SeamCurves(cid, side, [], []))

    def zip_and_record(a_ids, b_ids, a_side, b_side, axis, at):
        a = join_sides([side_of(c, a_side) for c in a_ids])
        b = join_sides([side_of(c, b_side) for c in b_ids])
        result = zip_seam(a, b, tolerance)
        triangles.extend(result.triangles)
        rows.append({"chunks": list(a_ids) + list(b_ids), "axis": axis, "at": float(at),
                     "strip_triangles": len(result.triangles),
                     "largest_gap": round(result.largest_gap, 6),
                     "median_gap": round(result.median_gap, 6),
                     "matched_vertices": result.matched_vertices,
                     "unmatched_vertices": result.unmatched_vertices})

    groups = {ix: column_seam_groups(column_lines(ys, ix), column_lines(ys, ix + 1))
              for ix in range(nx - 1)}
    for iy in range(ny):  # chunk order; a column seam where its lowest left chunk comes
        for ix in range(nx):
            a = iy * nx + ix
            for left, right in groups.get(ix, []):
                if left and left[0] == iy:
                    zip_and_record([r * nx + ix for r in left], [r * nx + ix + 1 for r in right],
                                   "xmax", "xmin", "x", xs[ix + 1])
            if iy + 1 < ny:
                zip_and_record([a], [a + nx], "ymax", "ymin", "y", column_lines(ys, ix)[iy + 1])
    if not corners:
        return triangles, rows
    border = BorderEdges.of(curves)
    index = StripIndex(triangles)
    for corner in sorted(corners):
        at_corner = corners[corner]
        # first the hole between the strips' ends alone, then one whose rim runs along a
        # chunk's border too (a T junction)
        _add_fills(triangles, index, fill_corner_holes(index, at_corner))
        _add_fills(triangles, index, fill_junction_holes(index, at_corner, border))
    return triangles, rows


def _add_fills(triangles: list, index: StripIndex, fills: list) -> None:
    """The fills that do not fold onto an edge the strips already use twice."""
    around = index.around({v for tri in fills for v in tri})
    kept = manifold_subset(fills, strip_edge_uses(around))
    triangles += kept
    index.add(kept)
