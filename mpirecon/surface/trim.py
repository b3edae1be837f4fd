"""Trimming what screened Poisson invents: vertices below the one density threshold, and
vertices farther (in x-y) than the support radius from every input point."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


def density_threshold(densities: np.ndarray, quantile: float) -> float:
    """Density below which vertices are trimmed: the given quantile of the vertex densities."""
    if quantile <= 0 or len(densities) == 0:
        return -math.inf
    return float(np.quantile(densities, quantile))


def support_mask(vertices: np.ndarray, support_xy: np.ndarray, radius: float) -> np.ndarray:
    """True for vertices whose horizontal distance to the nearest input point is at most
    ``radius``. Poisson closes every hole; this removes the surface it invents over x-y areas
    with no data (a data gap, the outside of a block), while walls (above their footprints,
    next to roof and ground points) stay."""
    if len(vertices) == 0:
        return np.zeros(0, dtype=bool)
    if len(support_xy) == 0:
        return np.zeros(len(vertices), dtype=bool)
    # only distances are asked: the unbalanced build answers the same, and is quicker to make
    tree = cKDTree(support_xy, balanced_tree=False)
    dist, _ = tree.query(vertices[:, :2], k=1, distance_upper_bound=radius * 1.0001)
    return dist <= radius

SUPPORT_MIN_CELLS = 1.5  # the support radius is never below this many finest cells


def auto_support_radius(spacings: float, spacing_xy: float, cell: float) -> float:
    """The support radius when none is given: ``spacings`` x the x-y point spacing
    (spacing.py), and never less than SUPPORT_MIN_CELLS cells: Poisson's iso-surface rounds
    off features by about a cell, so a radius below that would eat the surface's own edges
    whatever the spacing estimate says."""
    return max(spacings * spacing_xy, SUPPORT_MIN_CELLS * cell)
