"""How much of its input a mesh covers: the check that keeps a run from calling a mesh of a
few hundred triangles over a city a success.

Every chunk keeps an even sample of its core points (the probes, at most PROBES) when it reads
them, and once its final mesh is made counts the probes that lie within COVERAGE_CELLS finest
cells (the point spacing for ball pivoting and alpha shapes) of one of its vertices. The run's
coverage is the chunks' fractions weighted by their core points; a chunk that made no surface
(too few points, or none left after trimming) covers none of its points. Failed chunks are
reported on their own (exit status 3) and left out.

Points say how much of the input is meshed, not how much of the ground: a region 1,000 times
sparser than the rest holds a thousandth of the points per m^2, and a mesh that leaves it out
still covers 99.9% of them. So every chunk also keeps area probes, drawn at even steps of the
ground its core points stand for (each point the square of its local spacing, measured on the
chunk's own points: geometry/density.py), and the run reports the share of that ground the
mesh covers beside the share of the points, and warns below AREA_WARNING (the points alone
decide whether the run failed: a survey may honestly be mostly sparse ground, water or
fields, that the mesh leaves out).

A mesh vertex lies within about a cell of the surface it samples, so a point of a surface the
mesh follows is within a cell or two of a vertex; three cells leave room for the points that
Poisson smooths over (tree crowns, wires, noise). On the example block 99% of the points are
covered (docs/reliability.md); the threshold below which a run fails (config.MIN_COVERAGE,
--min-coverage) is far below what any honest mesh of its input gives and far above what a
trim that removed the surface leaves. Pure functions on arrays: no MPI.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.density import local_spacing

PROBES = 4096          # core points sampled per chunk (and as many area probes)
COVERAGE_CELLS = 3.0   # a probe within this many cells of a mesh vertex is covered
AREA_CELLS = 256       # cells across a chunk's own density grid (area probes)
AREA_WARNING = 0.9     # a mesh covering less of the input's ground is reported loudly


def probe_points(xyz: np.ndarray, probes: int = PROBES) -> np.ndarray:
    """An even, deterministic sample of at most ``probes`` of the points (rows in order)."""
    if len(xyz) <= probes:
        return np.array(xyz, dtype=np.float64).reshape(-1, 3)
    rows = np.linspace(0, len(xyz) - 1, probes).astype(np.int64)
    return np.asarray(xyz[rows], dtype=np.float64)


def area_probes(xyz: np.ndarray, core: np.ndarray, probes: int = PROBES):
    """Core points drawn at even steps of the ground they stand for, in row order
    (deterministic), and that ground (the store's units squared). ``xyz``: the chunk's points,
    its overlap included (so the density at the core's edge is measured on both sides);
    ``core``: which of them are its own."""
    rows = np.flatnonzero(core)
    if len(rows) == 0:
        return np.empty((0, 3)), 0.0
    xy = np.asarray(xyz[:, :2], dtype=np.float64)
    lo = xy.min(axis=0)
    span = xy.max(axis=0) - lo
    size = max(float(span.max()), 1e-9) / AREA_CELLS
    nx, ny = (np.floor(span / size).astype(np.int64) + 1)
    ix = np.minimum(((xy[:, 0] - lo[0]) / size).astype(np.int64), nx - 1)
    iy = np.minimum(((xy[:, 1] - lo[1]) / size).astype(np.int64), ny - 1)
    counts = np.bincount(iy * nx + ix, minlength=nx * ny).reshape(ny, nx)
    ground = local_spacing(counts, size)[iy[rows], ix[rows]] ** 2  # each core point's share
    total = np.cumsum(ground)
    n = min(probes, len(rows))
    picked = np.searchsorted(total, (np.arange(n) + 0.5) * total[-1] / n)
    return np.asarray(xyz[rows[np.minimum(picked, len(rows) - 1)]], dtype=np.float64), \
        float(total[-1])


def _vertex_tree(vertices: np.ndarray) -> cKDTree:
    # only distances are asked of it, which do not depend on how the tree is cut: the
    # unbalanced, uncompacted build is 2x faster to make for the same answers
    return cKDTree(vertices, balanced_tree=False, compact_nodes=False)


def _within(tree: cKDTree | None, probes: np.ndarray, radius: float) -> np.ndarray:
    """Which probes lie within ``radius`` of a vertex of ``tree`` (None: no vertices)."""
    if tree is None or len(probes) == 0:
        return np.zeros(len(probes), dtype=bool)
    dist, _ = tree.query(probes, k=1, distance_upper_bound=radius)
    return dist <= radius


def covered_probes(vertices: np.ndarray, probes: np.ndarray, radius: float) -> int:
    """How many probes lie within ``radius`` of a vertex."""
    if len(probes) == 0 or len(vertices) == 0:
        return 0
    return int(np.count_nonzero(_within(_vertex_tree(vertices), probes, radius)))


def chunk_coverage(vertices: np.ndarray, probes: np.ndarray | None,
                   cell: float | None, ground=None) -> dict | None:
    """A finished chunk's probes and how many its mesh covers (None without probes or a cell:
    a chunk kept by an older version, a surface made outside the pipeline); with ``ground``
    (area probes, the ground they stand for) the same of the ground, and the x-y box of the
    area probes left uncovered."""
    if probes is None or not cell:
        return None
    radius = COVERAGE_CELLS * cell
    tree = _vertex_tree(vertices) if len(vertices) else None  # one tree for both probes
    out = {"probes": int(len(probes)),
           "covered": int(np.count_nonzero(_within(tree, probes, radius))),
           "radius": float(radius)}
    if ground is not None and ground[0] is not None and len(ground[0]):
        on, area = ground
        missed = on[~_within(tree, on, radius)]
        out.update(area_probes=int(len(on)), area_covered=int(len(on) - len(missed)),
                   area=float(area),
                   uncovered_xy=([round(float(v), 3) for v in (*missed[:, :2].min(axis=0),
                                                               *missed[:, :2].max(axis=0))]
                                 if len(missed) else None))
    return out


def chunk_fraction(summary: dict) -> float | None:
    """The fraction of a chunk's core points its mesh covers, from its report row: measured
    on its probes; 0 for a chunk that has points but no mesh (failed, or too sparse to mesh);
    None when not measured (kept by an older version)."""
    probes = summary.get("coverage_probes")
    if summary.get("points", 0) == 0:
        return None
    if summary.get("status") != "done":
        return 0.0
    if not probes:
        return None
    return summary["coverage_covered"] / probes


def area_sums(summaries) -> tuple[float, float]:
    """(covered ground, ground) over chunk report rows that measured it; a chunk that has
    points but no mesh covers none of its ground."""
    covered, ground = 0.0, 0.0
    for s in summaries:
        area = s.get("input_area")
        if not area or s.get("points", 0) == 0:
            continue
        if s.get("status") == "done" and s.get("coverage_area") is not None:
            covered += s["coverage_area"] * area
        ground += area
    return covered, ground


def weighted_sums(summaries) -> tuple[float, int]:
    """(covered points, points) over chunk report rows, each chunk's fraction weighted by its
    core points; chunks that were not measured count in neither."""
    covered, points = 0.0, 0
    for s in summaries:
        fraction = chunk_fraction(s)
        if fraction is not None:
            covered += fraction * s["points"]
            points += s["points"]
    return covered, points
