"""Bounding boxes, the x-y grid of chunks, padded extents and the assignment of chunks to ranks.

Pure functions on numbers: everything here is tested without MPI.
Boxes are half-open on the max side ([xmin, xmax) x [ymin, ymax)) so that adjacent core boxes
never share a point; the last row and column of a grid are closed on the max side so that the
points on the bounding box's max face still belong to a chunk.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class Box:
    """An x-y rectangle. ``closed_x`` / ``closed_y`` make the max side inclusive (grid border)."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float
    closed_x: bool = False
    closed_y: bool = False

    def __post_init__(self):
        if not (self.xmax >= self.xmin and self.ymax >= self.ymin):
            raise ConfigError(f"box has max below min: {self.as_list()}")

    def as_list(self) -> list[float]:
        return [self.xmin, self.ymin, self.xmax, self.ymax]

    @property
    def width(self) -> float:
        return self.xmax - self.xmin

    @property
    def height(self) -> float:
        return self.ymax - self.ymin

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Boolean mask of the points inside the box (half-open unless closed on that axis)."""
        in_x = (x >= self.xmin) & ((x <= self.xmax) if self.closed_x else (x < self.xmax))
        in_y = (y >= self.ymin) & ((y <= self.ymax) if self.closed_y else (y < self.ymax))
        return in_x & in_y

    def overlaps(self, other: "Box") -> bool:
        return (self.xmin < other.xmax and other.xmin < self.xmax
                and self.ymin < other.ymax and other.ymin < self.ymax)

    def padded(self, dx: float, dy: float) -> "Box":
        """The box grown by dx on both x sides and dy on both y sides, closed on every side."""
        return Box(self.xmin - dx, self.ymin - dy, self.xmax + dx, self.ymax + dy,
                   closed_x=True, closed_y=True)


@dataclass(frozen=True)
class Chunk:
    """One cell of the chunk grid: the core box it owns and the padded box it reads."""

    id: int
    ix: int
    iy: int
    core: Box
    padded: Box


GRID_PATTERN = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_grid(text: str) -> tuple[int, int]:
    """'3x2' -> (3, 2); both counts must be positive."""
    match = GRID_PATTERN.match(text)
    if not match:
        raise ConfigError(f"grid must look like NXxNY (for example 3x2), got {text!r}")
    nx, ny = int(match.group(1)), int(match.group(2))
    if nx < 1 or ny < 1:
        raise ConfigError(f"grid counts must be at least 1, got {text!r}")
    return nx, ny


def bounding_box(xyz: np.ndarray) -> np.ndarray:
    """[xmin, ymin, zmin, xmax, ymax, zmax] of finite points; +inf/-inf when there are none
    (so that an empty rank's box is neutral in a MIN/MAX reduction)."""
    if len(xyz) == 0:
        return np.array([np.inf] * 3 + [-np.inf] * 3)
    return np.concatenate([xyz.min(axis=0), xyz.max(axis=0)])


def grid_lines(bbox_xy, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """The x positions of the grid's nx + 1 vertical lines and the y positions of its ny + 1
    horizontal ones, borders included and exact."""
    xmin, ymin, xmax, ymax = map(float, bbox_xy)
    xs = np.linspace(xmin, xmax, nx + 1)
    ys = np.linspace(ymin, ymax, ny + 1)
    xs[-1], ys[-1] = xmax, ymax  # exact borders despite rounding
    return xs, ys


def _quantile_cuts(weights: np.ndarray, edges: np.ndarray, lo: float, hi: float,
                   n: int) -> np.ndarray:
    """n + 1 positions from lo to hi where the cumulative weight (spread evenly inside each
    interval of ``edges``) reaches 1/n, 2/n, ... of the total; evenly spaced when there is no
    weight. Every interval keeps a sliver of width, so no chunk is empty of area."""
    cumulative = np.concatenate([[0.0], np.cumsum(weights)])
    total = cumulative[-1]
    if n == 1 or total <= 0 or hi <= lo:
        line = np.linspace(lo, hi, n + 1)
    else:
        inner = np.interp(total * np.arange(1, n) / n, cumulative, edges)
        line = np.concatenate([[lo], np.clip(inner, lo, hi), [hi]])
        # an empty stretch can put two cuts at one place: keep every chunk a sliver wide
        floor = 1e-6 * (hi - lo)
        for i in range(1, n):
            line[i] = max(line[i], line[i - 1] + floor)
        for i in range(n - 1, 0, -1):
            line[i] = min(line[i], line[i + 1] - floor)
    line[0], line[-1] = lo, hi
    return line


def _column_weights(counts: np.ndarray, cell_edges: np.ndarray, x0: float,
                    x1: float) -> np.ndarray:
    """Each row's weight inside the column [x0, x1]: the cells it cuts count by the fraction
    of their width inside it (the same even spread as the cuts assume)."""
    left, right = cell_edges[:-1], cell_edges[1:]
    inside = np.clip(np.minimum(right, x1) - np.maximum(left, x0), 0.0, None)
    return counts @ (inside / (right - left))


def balanced_lines(counts: np.ndarray, cell_origin, cell_size: float, bbox_xy, nx: int,
                   ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A k-d split at quantiles of a per-cell weight (``--split balanced``: points; ``cost``:
    predicted seconds), from ``counts[iy, ix]`` (spread evenly within a cell): nx columns cut
    where the weight left of a line is 1/nx, 2/nx, ... of all, then each column cut into ny
    rows at its own quantiles, so every chunk gets 1/(nx ny) of the weight whatever the shape
    of the density. Returns (xs, ys): xs the nx + 1 column lines, ys an (nx, ny + 1) array,
    row ``ix`` the lines of column ix. Borders are the box's own, exact."""
    xmin, ymin, xmax, ymax = map(float, bbox_xy)
    counts = np.asarray(counts, dtype=float)
    x_edges = cell_origin[0] + cell_size * np.arange(counts.shape[1] + 1)
    y_edges = cell_origin[1] + cell_size * np.arange(counts.shape[0] + 1)
    xs = _quantile_cuts(counts.sum(axis=0), x_edges, xmin, xmax, nx)
    ys = np.array([_quantile_cuts(_column_weights(counts, x_edges, xs[i], xs[i + 1]),
                                  y_edges, ymin, ymax, ny) for i in range(nx)])
    return xs, ys


def column_lines(ys: np.ndarray, ix: int) -> np.ndarray:
    """The row lines of column ix: one set for a rectilinear grid (1-D ``ys``), or column ix's
    own (a k-d split, 2-D ``ys``)."""
    ys = np.asarray(ys)
    return ys[ix] if ys.ndim == 2 else ys


def interior_seams(lines) -> np.ndarray:
    """Every interior seam of a grid as an axis-aligned segment, rows of (axis, at, lo, hi):
    axis 0 for a column line x = at (y from lo to hi), 1 for a row line y = at (x from lo to
    hi). Column lines run the whole height; row lines span their column."""
    xs, ys = lines
    xs = np.asarray(xs, dtype=float)
    y_all = np.asarray(ys, dtype=float)
    ylo, yhi = float(column_lines(y_all, 0)[0]), float(column_lines(y_all, 0)[-1])
    rows = [(0.0, float(x), ylo, yhi) for x in xs[1:-1]]
    for ix in range(len(xs) - 1):
        rows += [(1.0, float(y), float(xs[ix]), float(xs[ix + 1]))
                 for y in column_lines(y_all, ix)[1:-1]]
    return np.array(rows, dtype=float).reshape(-1, 4)


def make_grid(bbox_xy: tuple[float, float, float, float], nx: int, ny: int,
              overlap: float, lines=None) -> list[Chunk]:
    """Split the x-y bounding box into nx * ny chunks, row-major (id = iy * nx + ix).

    ``overlap`` is the fraction of a chunk's width (height) added on each side of its core box
    to form the padded box that the chunk reads, so that the surface near the core box's edges
    sees the data beyond them. ``lines``: the (xs, ys) of the grid lines, borders included
    (ys 2-D: each column's own rows, a k-d split)
    (balanced_lines); by default evenly spaced (grid_lines).
    """
    xmin, ymin, xmax, ymax = map(float, bbox_xy)
    if nx < 1 or ny < 1:
        raise ConfigError(f"grid counts must be at least 1, got {nx}x{ny}")
    if not (0.0 <= overlap <= 0.5):
        raise ConfigError(f"overlap must be between 0 and 0.5, got {overlap}")
    if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)) or xmax < xmin or ymax < ymin:
        raise ConfigError(f"bounding box is not finite and ordered: {[xmin, ymin, xmax, ymax]}")
    xs, ys = grid_lines((xmin, ymin, xmax, ymax), nx, ny) if lines is None else lines
    ys = np.asarray(ys)
    if len(xs) != nx + 1 or ys.shape[-1] != ny + 1 or (ys.ndim == 2 and len(ys) != nx) or \
            ys.ndim > 2 or np.any(np.diff(xs) < 0) or np.any(np.diff(ys, axis=-1) < 0):
        raise ConfigError(f"grid lines do not fit a {nx}x{ny} grid")
    chunks = []
    for iy in range(ny):
        for ix in range(nx):
            rows = column_lines(ys, ix)
            core = Box(float(xs[ix]), float(rows[iy]), float(xs[ix + 1]), float(rows[iy + 1]),
                       closed_x=(ix == nx - 1), closed_y=(iy == ny - 1))
            padded = core.padded(overlap * core.width, overlap * core.height)
            chunks.append(Chunk(id=iy * nx + ix, ix=ix, iy=iy, core=core, padded=padded))
    return chunks


def assign_chunks(costs: list[float] | np.ndarray, n_ranks: int) -> list[int]:
    """Owner rank of every chunk: longest-processing-time first onto the least loaded rank.

    Ties are broken by chunk id and rank number, so the result depends only on the inputs.
    """
    if n_ranks < 1:
        raise ConfigError(f"need at least one rank, got {n_ranks}")
    costs = np.asarray(costs, dtype=float)
    order = sorted(range(len(costs)), key=lambda i: (-costs[i], i))
    load = [0.0] * n_ranks
    owner = [0] * len(costs)
    for i in order:
        rank = min(range(n_ranks), key=lambda r: (load[r], r))
        owner[i] = rank
        load[rank] += costs[i]
    return owner


def chunk_line(chunk, axis: int) -> int:
    """The line of chunks across ``axis`` that ``chunk`` belongs to: its column for x (0),
    its row for y (1)."""
    return chunk.ix if axis == 0 else chunk.iy


def assign_columns(chunks, costs: list[float] | np.ndarray, n_ranks: int,
                   axis: int = 0) -> list[int]:
    """Owner rank of every chunk as contiguous runs along ``axis`` (0: x, 1: y): the chunks
    in column order (ix, then iy; for y, in row order) cut into ``n_ranks`` runs of about
    equal cost, each cut where the running cost is nearest its share. For the distributed
    solve, whose mesh comes back in slabs along that axis: a rank whose chunks are
    neighbouring columns (rows) reads the few slabs that reach them, not all.

    The balance is worse than assign_chunks' by at most one chunk per rank; the result
    depends only on the inputs."""
    if n_ranks < 1:
        raise ConfigError(f"need at least one rank, got {n_ranks}")
    costs = np.asarray(costs, dtype=float)
    if len(costs) and not costs.sum() > 0:  # nothing to weigh: as many chunks each
        costs = np.ones(len(costs))
    order = sorted(range(len(chunks)), key=lambda i: (chunk_line(chunks[i], axis),
                                                      chunk_line(chunks[i], 1 - axis), i))
    ends = np.cumsum(costs[order]) if len(order) else np.zeros(0)
    total = float(ends[-1]) if len(ends) else 0.0
    owner, first = [0] * len(chunks), 0
    if len(order) <= n_ranks:  # a chunk each, in column order
        for rank, i in enumerate(order):
            owner[i] = rank
        return owner
    for rank in range(n_ranks):
        if rank == n_ranks - 1:
            last = len(order)
        else:  # the cut nearest this rank's share, one chunk at least for it and each after
            share = total * (rank + 1) / n_ranks
            last = int(np.searchsorted(ends, share))
            if last < len(order) and (last == 0 or share - ends[last - 1] > ends[last] - share):
                last += 1
            last = min(max(last, first + 1), len(order) - (n_ranks - 1 - rank))
        for i in order[first:last]:
            owner[i] = rank
        first = last
    return owner
