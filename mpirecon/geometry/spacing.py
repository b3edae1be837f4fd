"""The spacing at which a surface is sampled, measured so that duplicates cannot shrink it.

A nearest-neighbour distance says little about real surveys: exact duplicates, points a
coordinate step (1 cm) from another, and points at the same x-y at another height (walls,
multiple returns) make most nearest neighbours near zero while the scan's spacing is a metre.
Every estimate taken from the spacing (the support radius, ball radii, alpha, the warnings)
would then shrink with them, and the support trim remove nearly the whole mesh.

What duplicates do not change is how the points fill space. Count the grid cells of width h
that hold a point, N(h), over a ladder of widths: where h is wider than the sampling, every
cell the surface crosses holds points and N falls as h^-2 (a surface); where h is narrower,
every sample site has its own cell and N stays flat, whatever the number of points at each
site. The width at which the log-log slope of N(h) rises through -1.5 is the sampling scale
of the surface: near-duplicates share their twin's cell at that width and do not count.
Scan lines (dense along the line, sparse across) give the coarser spacing, the gaps between
lines, which is what a trim must bridge.

The scale is turned into a spacing comparable to a median nearest-neighbour distance:
divided by KNEE_PER_SPACING, calibrated so that an even random sampling (the Poisson
process, which aerial LiDAR resembles) gives its own median nearest-neighbour distance. A
regular sampling (a grid, a scanner's pattern) fills space sooner, and its knee reads about a
third of its step; so the spacing is the larger of that figure and the median
nearest-neighbour distance once the points within a tenth of it of another are merged
(DUPLICATE_SPACINGS; the near-duplicates that would shrink it are then gone). Both are
measured on the same points: a duplicate-free sampling gives its own nearest-neighbour
spacing, random or regular, and duplicates change neither figure.

The store is measured on square patches of about PATCH_POINTS points centred on occupied
cells spread evenly over the occupied area (so sparse and dense parts count by their area),
and the median over the patches is taken. Pure functions on arrays: no MPI.
"""

from __future__ import annotations

import math

import numpy as np

from .arrays import count_distinct, distinct

SURFACE_SLOPE = -1.75   # N(h) falls at least this steeply: the ladder is in the surface regime
KNEE_SLOPE = -1.5       # ... and rises through this one at the sampling scale
STEPS_PER_OCTAVE = 4    # widths h, h / 2^(1/4), ...; slopes are taken over one octave
OFFSETS = (0.0, 0.5)    # grid shifts (in cells) averaged, so a regular sampling aligned with
#                         the grid gives no step
MAX_OCTAVES = 40        # from a quarter of the patch down to 2^-40 of that: a knee is found
#                         long before, unless every point is one site
# the knee of an even random sampling lies at 3.41 x its median nearest-neighbour distance
# (measured on 100 random patches of 4,096 points, 2-D and 3-D, with this ladder: 3.41 +- 0.06)
KNEE_PER_SPACING = 3.41
PATCHES = 32            # patches measured in a store or a cloud
PATCH_POINTS = 4096     # points in a patch (about)
DUPLICATE_SPACINGS = 0.1  # points closer than this many spacings to another are duplicates


def _occupied(points: np.ndarray, top: np.ndarray, width: float) -> float:
    """Cells of ``width`` holding at least one of the ``points`` (coordinates from 0 to
    ``top``), averaged over the grid shifts."""
    counts = []
    for shift in OFFSETS:
        keys = (points / width + shift).astype(np.int64)  # >= 0: floor
        span = (top / width + shift).astype(np.int64) + 1
        flat = keys[:, 0]
        for d in range(1, keys.shape[1]):
            flat = flat * span[d] + keys[:, d]
        counts.append(count_distinct(flat))
    return float(np.mean(counts))


def sampling_scale(points: np.ndarray) -> float:
    """The width at which ``points`` (one patch, x-y or x-y-z) turn from isolated sample
    sites into a surface (module docstring), or nan where the patch never looks like a
    surface (a line of points, one site)."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 16:
        return math.nan
    extent = np.ptp(points[:, :2], axis=0)
    # the narrower side: a strip narrower than the widest cells would look like a line
    top = float(min(extent)) / 4 if min(extent) > 0 else float(max(extent)) / 4
    if not top > 0:
        return math.nan
    # coordinates relative to the patch: cells of 2^-40 of it stay within int64
    points = points - points.min(axis=0)
    highest = points.max(axis=0)
    ratio = 2.0 ** (-1.0 / STEPS_PER_OCTAVE)
    widths, counts = [], []

    def occupied(j: int) -> float:
        while len(counts) <= j:
            widths.append(top * ratio ** len(widths))
            counts.append(_occupied(points, highest, widths[-1]))
        return counts[j]

    def slope(j: int) -> float:  # d log N / d log h over the octave below width j
        return -math.log2(occupied(j + STEPS_PER_OCTAVE) / occupied(j))

    in_surface, previous = False, None
    for j in range(MAX_OCTAVES * STEPS_PER_OCTAVE):
        s = slope(j)
        if not in_surface:
            in_surface = s <= SURFACE_SLOPE
            if not in_surface and s == 0:
                return math.nan  # every site alone in its cell, and never a surface
        elif s > KNEE_SLOPE:  # interpolate the crossing between octave windows j-1 and j
            t = (KNEE_SLOPE - previous) / (s - previous)
            centre = widths[j] * ratio ** (STEPS_PER_OCTAVE / 2)
            return float(centre * ratio ** (t - 1))
        previous = s
    return math.nan


def near_duplicates(points: np.ndarray, tolerance: float) -> np.ndarray:
    """True for every point within ``tolerance`` of a point kept before it in coordinate
    order (x, then y, then z): which points are duplicates depends on the points alone, not
    on their order. One pass: a point found a duplicate makes no other one."""
    from scipy.spatial import cKDTree

    drop = np.zeros(len(points), dtype=bool)
    if not tolerance > 0 or len(points) < 2:
        return drop
    pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    if len(pairs) == 0:
        return drop
    rank = np.empty(len(points), dtype=np.int64)  # each point's place in coordinate order
    rank[np.lexsort(np.asarray(points).T[::-1])] = np.arange(len(points))
    first = rank[pairs[:, 0]] < rank[pairs[:, 1]]
    earlier = np.where(first, pairs[:, 0], pairs[:, 1])
    later = np.where(first, pairs[:, 1], pairs[:, 0])
    order = np.argsort(rank[later], kind="stable")
    for a, b in zip(earlier[order].tolist(), later[order].tolist()):
        if not drop[a]:
            drop[b] = True
    return drop


def patch_spacing(points: np.ndarray) -> float:
    """One patch's spacing (module docstring): the larger of its sampling scale as a spacing
    and the median nearest-neighbour distance of its points without their near-duplicates;
    nan where the patch does not look like a surface."""
    from scipy.spatial import cKDTree

    knee = sampling_scale(points) / KNEE_PER_SPACING
    if not math.isfinite(knee):
        return math.nan
    distinct = points[~near_duplicates(points, DUPLICATE_SPACINGS * knee)]
    if len(distinct) < 2:
        return knee
    dist, _ = cKDTree(distinct).query(distinct, k=2)
    return max(knee, float(np.median(dist[:, 1])))


COARSE_CELLS = 32       # patch centres: the occupied ones of about this many regions across


def patch_blocks(counts: np.ndarray, patches: int = PATCHES,
                 points: int = PATCH_POINTS) -> list[tuple[int, int, int, int]]:
    """Square blocks of cells (ix0, ix1, iy0, iy1; ends exclusive) of a grid of point
    ``counts`` (shape ncy x ncx), each grown until it holds ``points`` points (or the whole
    grid) around the middle of one of ``patches`` regions (about COARSE_CELLS across) spread
    evenly over those that hold points: the patches spread by area, not by points, so a
    sparse part counts by the area it covers however few its points (cells finer than its
    spacing would be mostly empty there)."""
    ncy, ncx = counts.shape
    k = max(1, -(-max(ncx, ncy) // COARSE_CELLS))  # cells per region, across
    rows, cols = -(-ncy // k), -(-ncx // k)
    padded = np.zeros((rows * k, cols * k), dtype=np.int64)
    padded[:ncy, :ncx] = counts
    regions = padded.reshape(rows, k, cols, k).sum(axis=(1, 3))
    occupied = np.flatnonzero(regions.reshape(-1) > 0)
    if len(occupied) == 0:
        return []
    picked = distinct(occupied[np.linspace(0, len(occupied) - 1, patches).astype(np.int64)])
    table = np.zeros((ncy + 1, ncx + 1), dtype=np.int64)  # summed-area table
    table[1:, 1:] = counts.cumsum(axis=0).cumsum(axis=1)

    def block(ix, iy, r):  # cells within r of (ix, iy), clipped to the grid
        return max(0, ix - r), min(ncx, ix + r + 1), max(0, iy - r), min(ncy, iy + r + 1)

    def held(b):
        x0, x1, y0, y1 = b
        return table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0]

    blocks = []
    for region in picked.tolist():
        ry, rx = divmod(region, cols)
        iy, ix = min(ncy - 1, ry * k + k // 2), min(ncx - 1, rx * k + k // 2)
        lo, hi = 0, max(ncx, ncy)
        while lo < hi:  # the smallest half-width that holds enough points
            r = (lo + hi) // 2
            if held(block(ix, iy, r)) >= points:
                hi = r
            else:
                lo = r + 1
        blocks.append(block(ix, iy, lo))
    return blocks


def spacing_of_patches(patches, dims: int) -> float:
    """The median spacing of the patches (their first ``dims`` coordinates); 0.0 when no
    patch looks like a surface."""
    spacings = [patch_spacing(np.asarray(p, dtype=np.float64)[:, :dims]) for p in patches]
    spacings = [s for s in spacings if math.isfinite(s)]
    return float(np.median(spacings)) if spacings else 0.0


def cloud_spacing(xyz: np.ndarray, dims: int = 2, patches: int = PATCHES,
                  points: int = PATCH_POINTS) -> float:
    """The spacing of an in-memory cloud (x-y with ``dims`` 2, 3-D with 3): the points binned
    into about 64 x 64 cells over their x-y extent and measured on patches as a store is."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) < 16:
        return 0.0
    lo = xyz[:, :2].min(axis=0)
    extent = float(np.max(np.ptp(xyz[:, :2], axis=0)))
    if not extent > 0:
        return 0.0
    size = extent / 64
    ncx, ncy = (np.floor(np.ptp(xyz[:, :2], axis=0) / size).astype(np.int64) + 1).tolist()
    ix = np.minimum(((xyz[:, 0] - lo[0]) / size).astype(np.int64), ncx - 1)
    iy = np.minimum(((xyz[:, 1] - lo[1]) / size).astype(np.int64), ncy - 1)
    cell = iy * ncx + ix
    order = np.argsort(cell, kind="stable")
    offsets = np.searchsorted(cell[order], np.arange(ncx * ncy + 1))
    counts = np.diff(offsets).reshape(ncy, ncx)

    def rows(block):
        x0, x1, y0, y1 = block
        return np.concatenate([order[offsets[y * ncx + x0]:offsets[y * ncx + x1]]
                               for y in range(y0, y1)])

    return spacing_of_patches((xyz[rows(b)] for b in patch_blocks(counts, patches, points)),
                              dims)
