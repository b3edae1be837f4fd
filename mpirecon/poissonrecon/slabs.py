"""The distributed solve's geometry, as pure arithmetic: its cube (the run's lattice cube), the
slabs it cuts that cube into along the data's longer side (slab_axis; how many, from the
problem: not from the ranks, so that the mesh is the same on any number of them), the solver's
partition depth, how many slabs each rank's client solves, where the slab boundaries lie, and
where each chunk's points go in the points file. No MPI, no processes: the plan (planning/) uses
these too.

The solver cuts its cube along that axis into 2^p partitions (p: its --pDepth) and gives each
slab a run of them balanced by points; a slab's client holds one slab in memory at a time,
whatever number of slabs it solves (--multi). More slabs cost time (a boundary plane each) and less
memory per slab: measured on the example block at 0.2 m with one client, 1, 2, 4, 8, 16 slabs
took 35.0, 35.9, 38.3, 43.2, 48.1 s and 767, 547, 449, 374, 349 MB (docs/performance.md).
The plan picks the count from the surface's size and the memory a slab may take
(planning/costmodel.py); the solver's partition phase writes files into its temporary
directory: upstream's slabs x 2^p (MAX_PARTITION_FILES bounds that), patched (level 5) only
where a slab's share of the points has points, one open at a time.
"""

from __future__ import annotations

import math

import numpy as np

from ..surface.lattice import DEFAULT_SCALE, Lattice, lattice_cube, lattice_margin
from .programs import point_records

MAX_SLABS = 4096           # slabs, at most (--solver-slabs too)
# never fewer partitions than 2^6: the solver pads each slab by 4 partitions on each side, so
# finer partitions pad less space (the example block on 2 clients, 2 slabs, 3 rounds
# alternating: 2^6 took 0.78-0.93x the time of the solver's default 2^5; docs/performance.md)
PARTITION_DEPTH = 6
MAX_PARTITION_DEPTH = 12   # 4096 partitions
# slabs x 2^p files in the solve's temporary directory: what upstream's partition makes, and
# the patched one's worst case (every slab's share of the points in every partition)
MAX_PARTITION_FILES = 1 << 20
PARTITIONS_PER_SLAB = 4    # partitions with data per slab: the granularity of the balance
SLAB_PADDING = 4           # partitions a slab's client reads on each side (the solver's padSize)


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


def slab_axis(bbox, asked: str = "auto") -> int:
    """The axis the slabs follow (0: x, 1: y; the solver's --alignDir): ``asked``
    (--solver-axis x or y), or by default the data's longer horizontal side, so that every
    cut between two slabs runs across the shorter one. A slab's padding grows with its cuts'
    length, not with its width: eight copies of the example in a corridor 150 m by 800 m,
    cut across it, gave clients 1.46x K=1's memory and the server 2.08x; cut along it, 1.11x
    and 1.04x (docs/performance.md, "Weak scaling of memory")."""
    if asked in ("x", "y"):
        return "xy".index(asked)
    return 0 if bbox[3] - bbox[0] >= bbox[4] - bbox[1] else 1


def spanned_partitions(bbox, lattice: Lattice, depth: int, axis: int | None = None) -> int:
    """How many of the 2^depth partitions of the cube along ``axis`` (None: slab_axis) the
    data's extent reaches."""
    axis = slab_axis(bbox) if axis is None else axis
    step = lattice.side / 2 ** depth
    first = math.floor((bbox[axis] - lattice.corner[axis]) / step)
    last = math.ceil((bbox[3 + axis] - lattice.corner[axis]) / step)
    return max(1, int(last - first))


def slab_layout(wanted: int, bbox, lattice: Lattice, base_depth: int = 0,
                server_fits=None, axis: int | None = None) -> tuple[int, int]:
    """(slabs, partition depth) of a solve that wants ``wanted`` slabs: the smallest --pDepth
    from PARTITION_DEPTH (and at least the solver's ``base_depth``, which it must not exceed)
    at which the data's extent along ``axis`` (None: slab_axis) spans PARTITIONS_PER_SLAB
    partitions per slab (the solver
    balances whole partitions), at most MAX_PARTITION_DEPTH and the octree's depth, and no
    deeper than ``server_fits(depth, slabs)`` allows (the server's memory grows with the
    depth and the slabs: planning/costmodel.solve_server_peak); and at most as many slabs as
    the data then spans (fewer partitions per slab where the server stopped the depth).
    Depends on the problem, not on the ranks."""
    wanted = max(1, min(int(wanted), MAX_SLABS))
    ceiling = min(MAX_PARTITION_DEPTH, lattice.depth)
    depth = min(max(PARTITION_DEPTH, base_depth), ceiling)
    while depth < ceiling and (spanned_partitions(bbox, lattice, depth, axis)
                               < PARTITIONS_PER_SLAB * wanted):
        if server_fits is not None and not server_fits(
                depth + 1, min(wanted, spanned_partitions(bbox, lattice, depth + 1, axis))):
            break
        depth += 1
    # a slab is a whole number of partitions: never more slabs than the data spans
    return min(wanted, spanned_partitions(bbox, lattice, depth, axis)), depth


def padded_over_own(spanned: int, slabs: int) -> float:
    """The points the clients read over the survey's, for ``slabs`` even slabs over the
    ``spanned`` partitions the data reaches: each slab its own partitions and SLAB_PADDING
    more on each side that has a neighbour. Thin slabs read many times their own: 8.96 for
    1,309 slabs over 1,314 partitions, as the rehearsal's clients logged; 1.57 for its 4 slabs
    over 42, where they logged 1.59 (docs/performance.md, "The rehearsal at the reference
    layout"). The plan's time and memory models count a slab's own points."""
    spanned, slabs = max(int(spanned), 1), max(int(slabs), 1)
    return (spanned + 2 * SLAB_PADDING * (slabs - 1)) / spanned


def most_slabs_for_files(bbox, lattice: Lattice, base_depth: int = 0,
                         limit: int = MAX_PARTITION_FILES, server_fits=None,
                         axis: int | None = None) -> int:
    """The most slabs whose layout (slab_layout) writes at most ``limit`` partition files
    (at least one slab): more slabs need deeper partitions, and each slab's client writes one
    file per partition."""
    low, high = 1, MAX_SLABS  # the file count grows with the slabs: bisect
    while low < high:
        mid = (low + high + 1) // 2
        if partition_files(*slab_layout(mid, bbox, lattice, base_depth, server_fits,
                                        axis)) <= limit:
            low = mid
        else:
            high = mid - 1
    return low


def partition_files(slabs: int, depth: int) -> int:
    """How many files the solver's partition phase writes into its temporary directory at
    most: each slab's connection splits its share of the points into every partition
    (upstream's always; patched, into those where the share has points)."""
    return slabs * 2 ** depth


def open_files_needed(depth: int, threads: int, connections: int = 1) -> int:
    """The open files a client of ``connections`` slabs needs at once, at most: its largest
    slab's padded partitions while it solves (at most 2^depth), two temporary files per
    thread while it extracts the surface, a socket per slab, and some to spare. (Upstream's
    client held 2 x 2^depth + 3 while it partitioned; patched, level 5, one partition file at a
    time.)"""
    return 2 ** depth + 2 * threads + connections + 32


def clients_of_rank(slabs: int, rank: int, size: int) -> int:
    """How many of the slabs this rank's client solves (--multi): the slabs dealt out in
    turn, so the first slabs % size ranks take one more; 0 when there are more ranks."""
    return len(range(rank, slabs, size))


def slab_extents(ranges, lattice: Lattice, depth: int, axis: int = 0
                 ) -> list[tuple[float, float]]:
    """Each slab's range [start, end) along ``axis`` (slab_axis) in the run's coordinates,
    from its partition range (programs.slab_ranges: in partitions of the cube) and the cube
    (``depth``: the partition depth): its vertices lie in it (boundary planes included)."""
    step = lattice.side / 2 ** depth
    start = lattice.corner[axis]
    return [(start + a * step, start + b * step) for a, b in ranges]


def point_offsets(counts: dict[int, int], anchors: int = 2) -> dict[int, int]:
    """Where each chunk's records begin in the points file (in records): the anchors first,
    then the chunks in id order, so that the file does not depend on which rank holds which."""
    offsets, at = {}, anchors
    for chunk_id in sorted(counts):
        offsets[chunk_id], at = at, at + counts[chunk_id]
    return offsets
