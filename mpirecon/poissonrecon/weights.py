"""What each of the solver's partitions costs a client beyond its points: the weights that the
server's load balance adds to each partition's points (solver patch level 7,
MPIRECON_BALANCE_WEIGHTS), so that the slabs even out what their clients hold, not only their
points.

A client's memory follows its slab's points and its surface cells (planning/costmodel.py: at
solver patch level 7 about 381.5 B a point and 1,011.7 B a surface cell), and a slab of sparse
ground holds more surface for its points; balanced by points alone, the largest slab of 8
copies of the example block two wide held 1.41x the mean slab's surface (docs/performance.md,
"Weak scaling of memory"). A partition's weight is its surface cells in points: the store
cells' covered area inside it, over the finest cell squared, times POINTS_PER_SURFACE_CELL. A
store cell's area is shared by the partitions it overlaps in proportion to the overlap. Pure
numpy on the cell index; no MPI.
"""

from __future__ import annotations

import numpy as np

from ..surface.lattice import Lattice

WEIGHTS_ENV = "MPIRECON_BALANCE_WEIGHTS"
# a surface cell costs a client the memory of this many points: the client model's
# CLIENT_PER_SURFACE_CELL / CLIENT_PER_POINT as of solver patch level 7 (planning/costmodel.py,
# a layer above this one), the ratio the balance was measured with; level 8's refit says 3.08,
# not measured for the cuts yet (tests/test_balance_weights.py holds the two within 20%)
POINTS_PER_SURFACE_CELL = 1011.7 / 381.5


def partition_surface_cells(counts: np.ndarray, cell_origin, cell_size: float,
                            lattice: Lattice, depth: int, axis: int, cell: float) -> np.ndarray:
    """The surface cells of each of the cube's 2^``depth`` partitions along ``axis`` (0: x,
    1: y): the covered area of the store cells (``counts``: points per cell, rows along y,
    cell_size wide from cell_origin) inside it, over ``cell`` squared."""
    covered = np.asarray(counts) > 0
    # covered cells per column of store cells (slabs along x) or per row (along y)
    per_line = covered.sum(axis=0) if axis == 0 else covered.sum(axis=1)
    edges = cell_origin[axis] + cell_size * np.arange(len(per_line) + 1)
    # the covered area left of each store cell's edge, linear within a cell
    area = np.concatenate([[0.0], np.cumsum(per_line * cell_size * cell_size)])
    cuts = lattice.corner[axis] + lattice.side / 2 ** depth * np.arange(2 ** depth + 1)
    return np.diff(np.interp(cuts, edges, area)) / cell ** 2


def balance_weights(surface_cells: np.ndarray) -> np.ndarray:
    """Each partition's weight in points, whole numbers (the server adds them to its counts)."""
    return np.rint(POINTS_PER_SURFACE_CELL * np.asarray(surface_cells)).astype(np.int64)


def write_weights(path: str, weights: np.ndarray) -> None:
    """The weights as the patched server reads them: one whole number per partition, text."""
    np.savetxt(path, np.asarray(weights, dtype=np.int64), fmt="%d")
