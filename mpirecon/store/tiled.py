"""A survey that no store holds yet, described by one that exists: the store's cell index
tiled in mirrored copies (neighbouring copies meet where they are alike, so the tiling adds no
seam the store does not have) until it holds the points asked for. ``mpirecon plan --tile-to``
plans such a survey, the reference job's 1.18 billion points among them, from the example
block: its density and its cover, at the size of a city.

A store of that size would index its points in coarser cells (DEFAULT_CELLS_ACROSS over its
extent), so each copy's cells are merged, by a power of two, until the tiled index is at most
``most_cells_across`` wide. Merged cells cover a little more ground than the cells they merge
(``covered_ratio`` says how much more: 1.08 for the example block at 8 to 1); the plan's
surface cells, and with them its memory and time, grow with it.

Pure numpy on the cell index; no MPI, nothing read but what the caller passes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .format import StoreMeta

MOST_CELLS_ACROSS = 4096


@dataclass(frozen=True)
class TiledSurvey:
    meta: StoreMeta          # the tiled survey's attributes (its path: the store it copies)
    offsets: np.ndarray      # its cell index (rising offsets, as a store's)
    copies: tuple[int, int]  # copies along x and y
    merge: int               # store cells merged into one along each axis
    covered_ratio: float     # the ground its cells cover / the store's, per copy


def tiled_survey(meta: StoreMeta, offsets: np.ndarray, points: float,
                 most_cells_across: int = MOST_CELLS_ACROSS) -> TiledSurvey:
    """``meta``'s store (its cell index ``offsets``) tiled in mirrored copies, about as many
    across as along (a square survey), to at least ``points`` points."""
    if meta.point_count <= 0:
        raise ConfigError(f"{meta.path}: an empty store describes no survey to tile")
    if not (points >= meta.point_count and math.isfinite(points)):
        raise ConfigError(f"--tile-to {points:g}: a survey of at least the store's "
                          f"{meta.point_count} points")
    ncx, ncy = meta.cell_shape
    counts = np.diff(offsets).reshape(ncy, ncx)
    width, height = ncx * meta.cell_size, ncy * meta.cell_size
    wanted = math.ceil(points / meta.point_count)
    nx = max(1, round(math.sqrt(wanted * height / width)))  # square: nx x width ~ ny x height
    ny = math.ceil(wanted / nx)
    merge = 1
    while math.ceil(ncx / merge) * nx > most_cells_across or \
            math.ceil(ncy / merge) * ny > most_cells_across:
        merge *= 2
    copy = merged_counts(counts, merge)
    rows = [np.hstack([_mirrored(copy, i, j) for i in range(nx)]) for j in range(ny)]
    tiled = np.vstack(rows)
    size = meta.cell_size * merge
    (x0, y0), shape = meta.cell_origin, (tiled.shape[1], tiled.shape[0])
    bbox = (x0, y0, meta.bbox[2], x0 + shape[0] * size, y0 + shape[1] * size, meta.bbox[5])
    offsets_out = np.concatenate([[0], np.cumsum(tiled.ravel(), dtype=np.int64)])
    covered = np.count_nonzero(copy) * size ** 2 / (np.count_nonzero(counts)
                                                    * meta.cell_size ** 2)
    tiled_meta = dataclasses.replace(meta, point_count=int(offsets_out[-1]), bbox=bbox,
                                     cell_size=size, cell_shape=shape, sources=())
    return TiledSurvey(tiled_meta, offsets_out, (nx, ny), merge, float(covered))


def merged_counts(counts: np.ndarray, merge: int) -> np.ndarray:
    """Per-cell counts (rows along y) with ``merge`` x ``merge`` cells summed into one (the
    last row and column of merged cells take what is left)."""
    ny, nx = counts.shape
    rows = np.add.reduceat(counts, np.arange(0, ny, merge), axis=0)
    return np.add.reduceat(rows, np.arange(0, nx, merge), axis=1)


def _mirrored(copy: np.ndarray, i: int, j: int) -> np.ndarray:
    """Copy (i, j) of the tiling: every other copy flipped, so neighbours meet at a shared
    edge."""
    out = copy[:, ::-1] if i % 2 else copy
    return out[::-1, :] if j % 2 else out
