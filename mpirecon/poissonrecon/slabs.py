"""The distributed solve's geometry, as pure arithmetic: its cube (the run's lattice cube), the
slabs along x it cuts that cube into, which rank runs which slab's client, where the slab
boundaries lie, and where each chunk's points go in the points file. No MPI, no processes:
the plan (planning/) uses these too."""

from __future__ import annotations

import numpy as np

from ..surface.lattice import DEFAULT_SCALE, Lattice, lattice_cube, lattice_margin
from .programs import PARTITION_DEPTH, point_records, slab_starts


def solver_lattice(bbox, cell: float, origin, scale: float = DEFAULT_SCALE) -> Lattice:
    """The solver's cube: the lattice cube of the run's extent (as Open3D's chunks place
    theirs, on the lattice through ``origin`` with cells of ``cell``, ``scale`` times the
    extent: --scale)."""
    lo, hi = np.asarray(bbox[:3], float), np.asarray(bbox[3:], float)
    extent = float(np.max(hi - lo))
    return lattice_cube(np.stack([lo, hi]), cell, origin, lattice_margin(extent, cell, scale))


def anchor_records(lattice: Lattice) -> np.ndarray:
    """Two points at opposite corners of the cube: with --scale 1 the solver's cube is then
    exactly the lattice cube. The support trim removes the little surface they make."""
    corners = np.array([[0.0, 0.0, 0.0], [lattice.side] * 3])
    return point_records(corners, np.tile([0.0, 0.0, 1.0], (2, 1)))


def slab_count(config, n_ranks: int, bbox, lattice: Lattice) -> int:
    """How many slabs the solve cuts the cube into: --solver-slabs, or one per rank (each
    client costs a fixed ~265 MB besides its share of the problem, so more clients than ranks
    cost memory and time: docs/seams.md); at most the solver's partitions (1/2^PARTITION_DEPTH
    of the cube each) that the data spans along x, since a slab is a whole number of them."""
    step = lattice.side / 2 ** PARTITION_DEPTH
    first = np.floor((bbox[0] - lattice.corner[0]) / step)
    last = np.ceil((bbox[3] - lattice.corner[0]) / step)
    spanned = max(1, int(last - first))
    wanted = config.poisson.slabs if config.poisson.slabs is not None else n_ranks
    return max(1, min(wanted, spanned))


def slabs_of_rank(slabs: int, rank: int, size: int) -> list[int]:
    """The slabs whose clients this rank runs: every size-th, from its own rank on."""
    return list(range(rank, slabs, size))


def slab_boundaries_x(log_text: str, lattice: Lattice) -> list[float]:
    """x of the boundaries between the solver's slabs, from its log and its cube."""
    step = lattice.side / 2 ** PARTITION_DEPTH
    return [lattice.corner[0] + b * step for b in slab_starts(log_text)]


def point_offsets(counts: dict[int, int], anchors: int = 2) -> dict[int, int]:
    """Where each chunk's records begin in the points file (in records): the anchors first,
    then the chunks in id order, so that the file does not depend on which rank holds which."""
    offsets, at = {}, anchors
    for chunk_id in sorted(counts):
        offsets[chunk_id], at = at, at + counts[chunk_id]
    return offsets
