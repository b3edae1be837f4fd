"""The z range of a store's surfaces, found at ingest: where the points isolated far above or
below everything else (birds, multipath, unclassified noise) are left aside.

One Poisson lattice spans the store's extent, z included. A few such points kilometres away
would make every cell larger (20 points 3 km up took a survey's cell from 0.75 m to 27.5 m
at the same depth) while the run still said success. So ingest finds the highest and lowest
points that are not isolated, and runs leave out the points beyond them (counted in the
report; --keep-z-outliers keeps them).

A point is isolated when fewer than NEIGHBOURS other points lie in the box around it of
half-width NEIGHBOUR_SPACINGS x the local x-y spacing (geometry/density.py) and half-height
VERTICAL_SPACINGS x that spacing. Near the edge of a sparse region the spacing measured takes
in the dense neighbour's points, so the test is repeated at the spacing of the sparsest cell
within reach for as long as one is sparser: a sparse region's points are judged at its own.
Every point of a surface the mesh can follow has its own surface around it (a flat roof 25
samples in such a box, a wall or a tree crown more); a bird over a roof, a multipath echo
under a street, has none. Both sizes follow the survey's own density, so the rule reads the
same in metres or feet, dense or sparse. What it can take for isolated besides noise are thin
things Poisson cannot mesh at the survey's density anyway (the top of a mast); what it keeps
besides surfaces are clusters of NEIGHBOURS + 1 points or more (a flock of birds), which
then widen the lattice as before.

Only the extremes are tested: the cells are visited from the highest cell maximum down (the
maxima come from the write, so no extra pass over the points), and a cell's points from its
top down until one is not isolated; the same from below. Each test reads the few cells of
its box. A store whose points are nearly all isolated (a few points in all) keeps its
whole range.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass

import numpy as np

from ..geometry.density import local_spacing

log = logging.getLogger(__name__)

NEIGHBOUR_SPACINGS = 4.0   # the box's half-width, in local spacings
VERTICAL_SPACINGS = 10.0   # its half-height, in local spacings (walls, tree crowns, slopes)
NEIGHBOURS = 8             # fewer other points than this in its box: isolated
MOST_TESTS = 1_000_000     # points a rank tests before it gives up (keeps the whole range)


@dataclass(frozen=True)
class SurfaceZ:
    """The z range runs use, and the points left beyond it."""

    lo: float
    hi: float
    below: int = 0  # points under lo
    above: int = 0  # points over hi


def widen_extremes(lo: np.ndarray, hi: np.ndarray, cells: np.ndarray, z: np.ndarray) -> None:
    """Lower ``lo`` and raise ``hi`` (per cell) to these points' z; ``cells`` sorted."""
    if len(cells) == 0:
        return
    starts = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
    at = cells[starts]
    lo[at] = np.minimum(lo[at], np.minimum.reduceat(z, starts))
    hi[at] = np.maximum(hi[at], np.maximum.reduceat(z, starts))


class _Boxes:
    """Counts the points in a point's box, reading the store's cells under it."""

    def __init__(self, xyz, offsets, shape, cell_size, spacing):
        self.xyz, self.offsets, self.shape = xyz, offsets, shape
        self.cell_size, self.spacing = cell_size, spacing
        self.tests = 0
        self._read = (None, {})  # (cell, its boxes by bounds): a cell's batches read once

    def cell_points(self, c: int) -> np.ndarray:
        return np.asarray(self.xyz[self.offsets[c]:self.offsets[c + 1]])

    def isolated(self, c: int, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` (all in cell ``c``) are isolated: at the cell's spacing, and
        again at the spacing of the sparsest cell within reach for as long as one is sparser.
        Near the edge of a sparse region the spacing measured takes in its dense neighbour's
        points and rises towards the region's own with the distance from the edge; the box
        follows it there, so the region's points are judged at its own spacing."""
        ncx, ncy = self.shape
        cy, cx = divmod(c, ncx)
        s = self.spacing[cy, cx]
        alone = np.ones(len(points), dtype=bool)
        self.tests += len(points)
        for _ in range(64):  # the spacing only grows; a few rungs on any survey
            half, height = NEIGHBOUR_SPACINGS * s, VERTICAL_SPACINGS * s
            r = min(max(ncx, ncy), math.ceil(half / self.cell_size))
            x0, x1 = max(cx - r, 0), min(cx + r + 1, ncx)
            y0, y1 = max(cy - r, 0), min(cy + r + 1, ncy)
            near = self._box(c, x0, x1, y0, y1)
            for i in np.flatnonzero(alone):  # the point itself is in its own box
                d = np.abs(near - points[i])
                alone[i] = np.count_nonzero((d[:, 0] <= half) & (d[:, 1] <= half)
                                            & (d[:, 2] <= height)) - 1 < NEIGHBOURS
            reach = self.spacing[y0:y1, x0:x1]
            sparsest = reach[np.isfinite(reach)].max()
            if not alone.any() or sparsest <= 1.1 * s:
                break
            s = sparsest
        return alone

    def _box(self, c: int, x0, x1, y0, y1) -> np.ndarray:
        """The points of cells [x0, x1) x [y0, y1), read once for all of cell ``c``'s tests."""
        if self._read[0] != c:
            self._read = (c, {})
        boxes = self._read[1]
        if (x0, x1, y0, y1) not in boxes:
            boxes[(x0, x1, y0, y1)] = self._rows(x0, x1, y0, y1)
        return boxes[(x0, x1, y0, y1)]

    def _rows(self, x0, x1, y0, y1) -> np.ndarray:
        ncx = self.shape[0]
        rows = [np.asarray(self.xyz[self.offsets[y * ncx + x0]:self.offsets[y * ncx + x1]])
                for y in range(y0, y1)]
        return np.concatenate(rows) if rows else np.empty((0, 3))


def _extreme(boxes: _Boxes, cells, cell_z, sign: int):
    """This rank's highest (sign 1) or lowest (sign -1) point that is not isolated, as
    sign * z (-inf: none), and sign * z of the isolated points tested beyond it."""
    best, isolated = -np.inf, []
    heap = [(-sign * cell_z[c], int(c)) for c in cells]
    heapq.heapify(heap)
    while heap:
        key, c = heapq.heappop(heap)
        if -key <= best:
            break  # every point left is below the best found
        points = boxes.cell_points(c)
        z = sign * points[:, 2]
        order = np.argsort(-z, kind="stable")
        order = order[z[order] > best]
        done, batch = 0, 1
        while done < len(order):  # from the top, in batches that double, to the first kept
            part = order[done:done + batch]
            alone = boxes.isolated(c, points[part])
            if not alone.all():
                first = int(np.argmin(alone))
                isolated.extend(z[part[:first]].tolist())
                best = z[part[first]]
                break
            isolated.extend(z[part].tolist())
            done, batch = done + len(part), 2 * batch
            if boxes.tests > MOST_TESTS:
                return None, []
    return best, isolated


@dataclass(frozen=True)
class Extremes:
    """What one rank found among its cells: sign * z of its highest and lowest point that is
    not isolated (-inf: none; None: gave up), and of the isolated points tested beyond."""

    hi: float | None
    lo: float | None
    above: tuple = ()
    below: tuple = ()


def search_extremes(xyz, offsets, shape, cell_size, cell_lo, cell_hi, part: int,
                    parts: int) -> Extremes:
    """This rank's share (``part`` of ``parts``) of the cells holding points, searched from
    the top and from the bottom. ``xyz``: the store's points (an h5py dataset or an array),
    cell-sorted; ``cell_lo``/``cell_hi``: every cell's extremes. No MPI."""
    ncx, ncy = shape
    counts = np.diff(offsets)
    spacing = local_spacing(counts.reshape(ncy, ncx), cell_size)
    mine = np.array_split(np.flatnonzero(counts), parts)[part]
    boxes = _Boxes(xyz, offsets, shape, cell_size, spacing)
    hi, above = _extreme(boxes, mine, cell_hi, 1)
    if hi is None:
        return Extremes(None, None)
    lo, below = _extreme(boxes, mine, cell_lo, -1)
    return Extremes(hi, lo, tuple(above), tuple(below))


def agree(comm, found: Extremes) -> SurfaceZ | None:
    """Collective: the range of the store's points that are not isolated, and how many lie
    beyond it, from every rank's search; None where it cannot be judged (no point, or nearly
    every one, is isolated, or a rank tested more than MOST_TESTS points)."""
    from mpi4py import MPI

    judged = comm.allreduce(found.hi is not None and found.lo is not None, op=MPI.LAND)
    if not judged:
        log.warning("more than %d isolated points on one rank: runs use the store's whole z "
                    "range", MOST_TESTS)
        return None
    top, bottom = comm.allreduce(found.hi, op=MPI.MAX), -comm.allreduce(found.lo, op=MPI.MAX)
    if not (np.isfinite(top) and np.isfinite(bottom)):
        return None
    above = comm.allreduce(sum(z > top for z in found.above))
    below = comm.allreduce(sum(-z < bottom for z in found.below))
    return SurfaceZ(float(bottom), float(top), int(below), int(above))
