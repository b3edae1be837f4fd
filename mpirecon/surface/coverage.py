"""How much of its input a mesh covers: the check that keeps a run from calling a mesh of a
few hundred triangles over a city a success.

Every chunk keeps an even sample of its core points (the probes, at most PROBES) when it reads
them, and once its final mesh is made counts the probes that lie within COVERAGE_CELLS finest
cells (the point spacing for ball pivoting and alpha shapes) of one of its vertices. The run's
coverage is the chunks' fractions weighted by their core points; a chunk that made no surface
(too few points, or none left after trimming) covers none of its points. Failed chunks are
reported on their own (exit status 3) and left out.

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

PROBES = 4096          # core points sampled per chunk
COVERAGE_CELLS = 3.0   # a probe within this many cells of a mesh vertex is covered


def probe_points(xyz: np.ndarray, probes: int = PROBES) -> np.ndarray:
    """An even, deterministic sample of at most ``probes`` of the points (rows in order)."""
    if len(xyz) <= probes:
        return np.array(xyz, dtype=np.float64).reshape(-1, 3)
    rows = np.linspace(0, len(xyz) - 1, probes).astype(np.int64)
    return np.asarray(xyz[rows], dtype=np.float64)


def covered_probes(vertices: np.ndarray, probes: np.ndarray, radius: float) -> int:
    """How many probes lie within ``radius`` of a vertex."""
    if len(probes) == 0 or len(vertices) == 0:
        return 0
    dist, _ = cKDTree(vertices).query(probes, k=1, distance_upper_bound=radius)
    return int(np.count_nonzero(dist <= radius))


def chunk_coverage(vertices: np.ndarray, probes: np.ndarray | None,
                   cell: float | None) -> dict | None:
    """A finished chunk's probes and how many its mesh covers (None without probes or a cell:
    a chunk kept by an older version, a surface made outside the pipeline)."""
    if probes is None or not cell:
        return None
    radius = COVERAGE_CELLS * cell
    return {"probes": int(len(probes)), "covered": covered_probes(vertices, probes, radius),
            "radius": float(radius)}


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
