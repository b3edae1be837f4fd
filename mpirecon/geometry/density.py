"""How densely the points cover the ground around every cell of the store's index: the local
x-y spacing, sqrt(area / points) over the smallest square of cells around the cell that holds
DENSITY_POINTS points (found on a summed-area table of the cell counts). A sparse region is
so measured on its own points and a dense one on its own, whatever the cell size: a rule
that must follow the survey's own density (what counts as isolated in z, store/zrange.py;
how much ground a point stands for, surface/coverage.py) holds on any survey, in any unit.

Near the edge of a region the square also takes in its neighbour's points, so the spacing
there lies between the two regions' own. Pure functions on arrays: no MPI.
"""

from __future__ import annotations

import numpy as np

DENSITY_POINTS = 8  # points the square around a cell must hold (a few spacings across; a
#                     pair of duplicates cannot make it)


def _summed(counts: np.ndarray) -> np.ndarray:
    table = np.zeros((counts.shape[0] + 1, counts.shape[1] + 1))
    table[1:, 1:] = counts.cumsum(axis=0).cumsum(axis=1)
    return table


def _square(table: np.ndarray, iy, ix, r, shape):
    """Points and cells in the squares of half-width ``r`` cells around cells (iy, ix),
    clipped to the grid."""
    ncy, ncx = shape
    y0, y1 = np.maximum(iy - r, 0), np.minimum(iy + r + 1, ncy)
    x0, x1 = np.maximum(ix - r, 0), np.minimum(ix + r + 1, ncx)
    points = table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0]
    return points, (y1 - y0) * (x1 - x0)


def local_spacing(counts: np.ndarray, cell_size: float,
                  points: int = DENSITY_POINTS) -> np.ndarray:
    """(NCY, NCX) points per cell -> (NCY, NCX) local x-y spacing (the store's units): over
    the smallest square of (2r + 1)^2 cells around each cell (clipped to the grid) that holds
    at least ``points`` points, or the whole grid where none does; inf where that holds none."""
    counts = np.asarray(counts, dtype=np.float64)
    shape = counts.shape
    table = _summed(counts)
    iy, ix = np.indices(shape)
    lo = np.zeros(shape, dtype=np.int64)
    hi = np.full(shape, max(shape), dtype=np.int64)
    while np.any(lo < hi):  # per cell, the smallest half-width whose square holds enough
        mid = (lo + hi) // 2
        enough = _square(table, iy, ix, mid, shape)[0] >= points
        hi = np.where(enough, mid, hi)
        lo = np.where(enough, lo, mid + 1)
    held, cells = _square(table, iy, ix, lo, shape)
    with np.errstate(divide="ignore"):
        return np.where(held > 0, cell_size * np.sqrt(cells / np.maximum(held, 1)), np.inf)
