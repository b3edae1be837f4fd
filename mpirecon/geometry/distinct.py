"""The distinct values of an array, by one sort.

numpy 2.3 and later answer a plain ``np.unique(a)`` (no index, inverse or counts asked) with a
hash table: on numpy 2.4 that took 10-25x the time of a sort on integer keys, from the
4,096 cell keys of a spacing patch (0.4 ms against 0.04 ms) to 2 M of them (1.1 s against
0.04 s). The variants that return indices or counts still sort and need nothing here.
Meant for integer keys: NaNs are not merged into one."""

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
