"""Two numpy primitives done the fast way, with the same results.

- Distinct values by one sort. numpy 2.3 and later answer a plain ``np.unique(a)`` (no index,
  inverse or counts asked) with a hash table: on numpy 2.4 that took 10-25x the time of a sort
  on integer keys, from the 4,096 cell keys of a spacing patch (0.4 ms against 0.04 ms) to 2 M
  of them (1.1 s against 0.04 s). The variants that return indices or counts still sort and
  need nothing here. Meant for integer keys: NaNs are not merged into one.
- Sums by index by ``np.bincount``, not ``np.add.at``: 14x faster on the sums of a mesh's
  vertex normals (300,000 triangles: 0.23 s against 0.017 s; the whole of vertex_normals
  0.56x, benchmarks/primitives_benchmark.py), and the same bits, since both add in the order
  of the array.
"""

from __future__ import annotations

import numpy as np


def _starts(ordered: np.ndarray) -> np.ndarray:
    """Where each run of equal values of a sorted 1-D array begins."""
    if len(ordered) == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.empty(len(ordered), dtype=bool)
    new[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=new[1:])
    return np.flatnonzero(new)


def distinct(values: np.ndarray) -> np.ndarray:
    """The sorted distinct values of ``values`` (flattened): ``np.unique(values)``."""
    ordered = np.sort(np.asarray(values).reshape(-1))
    return ordered[_starts(ordered)]


def count_distinct(values: np.ndarray) -> int:
    """How many distinct values ``values`` holds: ``len(np.unique(values))``."""
    ordered = np.sort(np.asarray(values).reshape(-1))
    return len(_starts(ordered))


def sums_by_index(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """(n, columns) float64 sums of the rows of ``values`` (one per entry of ``index``, all
    below ``n``) by their index: ``out = zeros((n, columns)); np.add.at(out, index, values)``,
    bit for bit."""
    index = np.asarray(index).reshape(-1)
    values = np.asarray(values, dtype=np.float64)
    values = values[:, None] if values.ndim == 1 else values
    out = np.empty((n, values.shape[1]), dtype=np.float64)
    for c in range(values.shape[1]):
        out[:, c] = np.bincount(index, weights=values[:, c], minlength=n)
    return out
