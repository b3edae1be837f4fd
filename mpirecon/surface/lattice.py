"""The one Poisson lattice of a run: the finest cell (from --resolution, or --depth for the
largest chunk) and the octree cubes placed on it, so that every chunk (and the distributed
solve) solves on the same finest cells. Pure functions on numbers."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import DEFAULT_DEPTH, ReconstructionConfig


@dataclass(frozen=True)
class Lattice:
    """A Poisson octree cube placed on a global lattice: its corner ``corner`` is a lattice
    point and its side is 2^depth cells of ``cell``. Two chunks with cubes on the same lattice
    solve on the same finest cells where they overlap, so their surfaces agree far better at
    the seam than with cubes fitted to each chunk's points."""

    corner: tuple[float, float, float]
    cell: float
    depth: int

    @property
    def side(self) -> float:
        return self.cell * 2 ** self.depth

DEFAULT_SCALE = 1.1     # --scale: the cube is 1.1 x the extent, Poisson's own default
MARGIN_CELLS = 8        # and the margin at least this many cells


def lattice_margin(extent: float, cell: float, scale: float = DEFAULT_SCALE) -> float:
    """Room left between a chunk's points and the faces of its Poisson cube: --scale as
    Poisson means it (the cube ``scale`` times the extent, so (scale - 1) / 2 of it on each
    side), and never less than MARGIN_CELLS cells."""
    return max((scale - 1.0) / 2 * extent, MARGIN_CELLS * cell)


def cell_for_depth(extent: float, depth: int, scale: float = DEFAULT_SCALE) -> float:
    """Lattice cell width at which a chunk of the given extent, with lattice_margin on both
    sides and one cell of alignment slack, fits 2^depth cells: the meaning of --depth when
    all chunks share one lattice."""
    n = 2 ** depth
    candidates = [scale * extent / max(n - 2, 1)]
    if n > 2 * MARGIN_CELLS + 2:
        candidates.append(extent / (n - 2 * MARGIN_CELLS - 2))
    return max(candidates)


def lattice_cube(xyz: np.ndarray, cell: float, origin, margin: float) -> Lattice:
    """The smallest lattice cube (lattice through ``origin`` with spacing ``cell``) holding
    the points with ``margin`` to spare on every side (Poisson's own default is 5%)."""
    lo = xyz.min(axis=0) - margin
    hi = xyz.max(axis=0) + margin
    origin = np.asarray(origin, dtype=np.float64)
    corner = origin + np.floor((lo - origin) / cell) * cell
    need = float(np.max(hi - corner))
    depth = max(1, int(math.ceil(math.log2(max(need / cell, 1.0)))))
    return Lattice(tuple(float(v) for v in corner), float(cell), depth)


def lattice_cell(extent: float, config: ReconstructionConfig) -> float:
    """The finest Poisson cell width: --resolution, or what --depth gives a chunk of this
    extent (the largest chunk's extent, when the pipeline plans the grid)."""
    pc = config.poisson
    if pc.resolution is not None:
        return pc.resolution
    return cell_for_depth(extent, pc.depth if pc.depth is not None else DEFAULT_DEPTH, pc.scale)
