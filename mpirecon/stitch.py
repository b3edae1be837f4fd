"""Planning the seam closing over the whole grid, on rank 0, from the chunks' seam polylines.

Each interior seam is zipped once (the chunk below in x or y is side A, its neighbour side B);
then the small polygon where four seams meet at an interior grid corner is filled.
"""

from __future__ import annotations

from .seams import SeamCurves, fill_corner_holes, manifold_subset, strip_edge_uses, zip_seam


def neighbour_sides(ix: int, iy: int, nx: int, ny: int) -> dict[str, tuple[int, int]]:
    """The sides of chunk (ix, iy) that face another chunk, and that chunk's (ix, iy)."""
    sides = {}
    if ix > 0:
        sides["xmin"] = (ix - 1, iy)
    if ix < nx - 1:
        sides["xmax"] = (ix + 1, iy)
    if iy > 0:
        sides["ymin"] = (ix, iy - 1)
    if iy < ny - 1:
        sides["ymax"] = (ix, iy + 1)
    return sides


def stitch_grid(curves: dict[int, dict[str, SeamCurves]], corners: dict[tuple, set],
                nx: int, ny: int, tolerance: float, seam_values) -> tuple[list, list[dict]]:
    """Strip triangles (as (chunk, local index) triples) for every interior seam and corner,
    and a figure row per seam. ``curves[chunk][side]`` may be missing for an empty chunk."""
    triangles: list[tuple] = []
    rows = []
    xs, ys = seam_values
    for iy in range(ny):
        for ix in range(nx):
            a = iy * nx + ix
            for side, other_side, (jx, jy), value in (
                    ("xmax", "xmin", (ix + 1, iy), xs[ix + 1] if ix + 1 < nx else None),
                    ("ymax", "ymin", (ix, iy + 1), ys[iy + 1] if iy + 1 < ny else None)):
                if jx >= nx or jy >= ny:
                    continue
                b = jy * nx + jx
                ca = curves.get(a, {}).get(side, SeamCurves(a, side, [], []))
                cb = curves.get(b, {}).get(other_side, SeamCurves(b, other_side, [], []))
                result = zip_seam(ca, cb, tolerance)
                triangles.extend(result.triangles)
                rows.append({"chunks": [a, b], "axis": "x" if side == "xmax" else "y",
                             "at": float(value), "strip_triangles": len(result.triangles),
                             "largest_gap": round(result.largest_gap, 6),
                             "median_gap": round(result.median_gap, 6),
                             "matched_vertices": result.matched_vertices,
                             "unmatched_vertices": result.unmatched_vertices})
    for corner in sorted(corners):
        fills = fill_corner_holes(triangles, corners[corner])
        # a corner fill must not fold onto edges the strips already use twice
        triangles = triangles + manifold_subset(fills, strip_edge_uses(triangles))
    return triangles, rows
