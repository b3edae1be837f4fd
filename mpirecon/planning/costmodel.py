"""What a chunk will cost, predicted before any point is read: its peak memory, its triangles
and its time, from the store's cell index (points, and the x-y area the points cover) and the
finest cell width.

    surface cells  C = covered area / cell^2   (the finest cells an aerial surface crosses)
    refined cells  S = C / (1 + C / (CELLS_PER_POINT x points))
                   (Poisson's octree refines only where it has samples: below the point
                   spacing a finer cell adds few nodes, so S saturates at about
                   CELLS_PER_POINT x points)
    peak RSS       = RSS_BASE + RSS_PER_POINT x points + RSS_PER_CELL x S
    triangles      = TRIANGLES_PER_CELL x S'  (Poisson's surface before trimming; S' is S
                                                with its own saturation constant)
    seconds        = SECONDS_PER_POINT x points + SECONDS_PER_CELL x S   (one thread)

The coefficients are least-squares fits to measurements of this code: every chunk of several
grids and resolutions of the Montpellier example run alone in its own process, its peak RSS
taken from the run's report (benchmarks/plan_calibration.py prints the data, the fit and each
chunk's error; docs/performance.md has them). RSS_BASE is the fixed cost of a rank (Python,
numpy, Open3D, MPI, h5py loaded) plus what the fit cannot tell apart from it.

Pure functions on numbers and the cell index; no MPI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.grid import Box
from ..store.format import cell_block

# Fitted by benchmarks/plan_calibration.py on 2026-12-13: 54 chunks (grids 1x1, 2x2, 3x3, 4x1 at
# resolutions 0.3, 0.2, 0.15 m) of the Montpellier example, one thread, Open3D 0.20, 2-core VM.
# Peak RSS within 10.7% on every chunk (mean 3.9%; 11.1% predicting each grid x resolution
# from the others); triangles mean 14%, time mean 11% (docs/performance.md).
RSS_BASE = 194.8e6          # bytes: an idle rank (Python, numpy, Open3D, MPI, h5py) and more
RSS_PER_POINT = 0.0         # bytes per point read (the fit, kept >= 0, puts it all in cells)
RSS_PER_CELL = 6547.0       # bytes per refined cell
CELLS_PER_POINT = 0.6677    # where the octree's refined cells saturate, per point
TRIANGLES_PER_CELL = 12.67  # untrimmed Poisson triangles per refined cell ...
TRIANGLE_CELLS_PER_POINT = 0.5427  # ... with the triangles' own saturation
SECONDS_PER_POINT = 1.954e-5
SECONDS_PER_CELL = 1.363e-4
# The distributed solve's own processes (--solver distributed). Fitted by
# benchmarks/fit_cost_model.py (by the least worst relative error) to the runs of
# benchmarks/results/solve_scale_*.json and server_memory_*.json; its output,
# benchmarks/results/cost_model_fit.json, has every process against these constants and
# against a fit that leaves out its group of near-duplicates (docs/performance.md, "The
# memory model", quotes the errors). PoissonRecon 18.75 as patched here, one thread.
#
# A client solves its slabs one after the other (--multi): its peak is a fixed part and its
# largest slab's points and surface cells (the store cells' covered x-y area / cell^2, not
# saturated). Points count apart from cells: the solver's samples and octree follow the
# points where they outnumber the cells (walls, trees). The partition depth and the octree's
# depth cost a client little (within the noise over 2^6 to 2^10 partitions, depths 10 to 13).
# Not counted yet: the padding along a slab's cuts, which grows with their length, and a
# largest slab with more surface than its points say (benchmarks/results/solve_scale_weak.json:
# -9% at 8 copies two wide, -21% for slabs cut across a corridor; docs/performance.md, "Weak
# scaling of memory"; the slabs follow the data's longer side to keep the cuts short).
# Fitted on 2026-12-25 to the clients of solver patch levels 8 and 9 alone (32-bit node
# indices: a client 7-25% smaller than level 7's for the same slab): the example block at
# 0.15-0.4 m and 1-40 slabs, and 1-16 copies of it; every client within 7.2%, 17.1% leaving
# each out; a held-out 20 M-point run (slabs of up to 918,000 points) +12%.
CLIENT_BASE = 273.5e6             # bytes: a client with almost nothing to solve
CLIENT_PER_POINT = 237.7          # bytes per point of the slab it holds
CLIENT_PER_SURFACE_CELL = 731.7   # bytes per surface cell of that slab
SLAB_IMBALANCE = 1.25         # the largest slab's points and cells / the mean: whole partitions
# The server (beside rank 0) solves the coarse system that every slab shares, over the whole
# cube, down to the partition depth p: a fixed part, a part per covered cell of depth p (the
# x-y cells of depth p the surface crosses: the coarse tree) and a part per such cell of one
# slab (the coarse sub-tree of a slab it reads). Nothing in it grows with the slabs since
# scripts/patch_poissonrecon.py's level 3 (upstream's grew as slabs x 4^p: its load
# balance's table and every slab's coarse map); a part per cell of the 2^p x 2^p
# cross-section fits to zero (the strip's servers against the terrain's).
SERVER_BASE = 96.15e6              # bytes: the server with almost nothing to share
SERVER_PER_COVERED_CELL = 827.7    # bytes per covered x-y cell of depth p
SERVER_PER_SLAB_CELL = 287.0       # bytes per covered x-y cell of depth p, over the slabs
# Before all that, with little else held, the server's load balance (scripts/poissonrecon/
# MpireconBalance.inl, patch level 4) holds at most a trie path of bits+1 nodes per state it
# looks at (16 B a node, up to twice that while a vector grows, and 5 B more while it compacts)
# and 4 B per state, where bits is the bit length of the largest slab's points and the states
# are at most slabs x (partitions - slabs + 1). A bound: benchmarks/balance_search_benchmark.py
# measures 0.1-0.2 of it at 2^11 partitions and 1,309 slabs.
BALANCE_BYTES_PER_NODE = 2 * 16 + 5
BALANCE_BYTES_PER_STATE = 4
SERVER_PEAK = SERVER_BASE     # what rank 0 sets aside for it before the layout is known
SERVER_MEMORY = 1e9           # bytes the server may take: the partitions stop deepening there
SLAB_MEMORY = 1e9             # bytes a client may take for one slab: --solver-slab-memory
# ... and slabs of about this many surface cells, so that a problem has slabs for many ranks
# (never counted from the ranks: the mesh must not depend on them). A slab costs time (its
# padding: 1, 4, 8 slabs of the example block at 0.2 m on one client took 35, 38, 43 s; on 2
# ranks at depth 10, 2 slabs 32 s and 4 slabs 39 s): 200,000 cells keep the example block to 2
PARALLEL_SLAB_CELLS = 200_000
MIN_SLABS = 2  # ... and never fewer than this by default (a laptop has two cores)
EVEN_DEAL = 8  # ... in a count that deals out evenly over 1, 2, 4 and 8 ranks
# The distributed solve's ranks themselves (their solver processes apart) run no Open3D solve.
# A rank's own peak is the largest of three stages, each measured as the rank's high-water
# mark when it ended (the report's timeline, peak_rss_bytes): its read (its chunks' points
# with their normals, float32, until the points file is written, and the largest chunk's
# read, duplicate merge and normals on top), its cut (the surfaces of one column of its
# chunks cut from the slab meshes, and one chunk's surface made of its cut; the cuts wait on
# disk) and its finish (one chunk's surface back from disk, trimmed and clipped). After the
# read a rank's resident base is lower (the points and the reader's buffers are gone).
DIST_RSS_BASE = 287.9e6                 # bytes: a rank reading, scipy, Open3D, h5py, MPI loaded
DIST_BYTES_PER_POINT = 30.6             # float32 x y z and normal, per point held, and more
DIST_NORMALS_BYTES_PER_POINT = 118.5    # one chunk read, merged, its normals: per its point
DIST_AFTER_READ_BASE = 190.4e6          # bytes: a rank after its read
DIST_BYTES_PER_SURFACE_CELL = 779.9     # one column of its chunks cut: per its surface cell
DIST_CUT_BYTES_PER_CHUNK_CELL = 325.7   # ... and the surface made of one chunk's cut
DIST_FINISH_BYTES_PER_SURFACE_CELL = 3299.2  # its largest chunk's surface back and trimmed
DIST_CONSTANTS = (DIST_RSS_BASE, DIST_BYTES_PER_POINT, DIST_NORMALS_BYTES_PER_POINT,
                  DIST_AFTER_READ_BASE, DIST_BYTES_PER_SURFACE_CELL,
                  DIST_CUT_BYTES_PER_CHUNK_CELL,
                  DIST_FINISH_BYTES_PER_SURFACE_CELL)  # in distributed_own_peak's order
# The distributed solve's time, one thread unless said. A client solves its slabs one after
# the other, each in a fixed part and a part per surface cell and per point it reads, its
# padding's included (slabs.padded_over_own). Fitted by benchmarks/fit_time_model.py (the
# least worst relative error) to every one-thread solve on at most 2 ranks of
# benchmarks/results (the rehearsal's 1,309 and 4 slabs, the 50 M city, the example block);
# benchmarks/results/time_model_fit.json has each run against it. With t threads a client's
# time is (f + (1 - f) / t) of one thread's, f fitted to one client at 1 and 2 threads on this
# 2-core machine (more threads than 2: an extrapolation). The server's serial work, while
# every client waits: its coarse solve per covered x-y cell of the partition depth, and the
# trees it merges per boundary between slabs (the rehearsal's, at 2^11 and 1,309 slabs). The
# ranks' own stages (read, normals, points file, cut, trim, write) per point of a rank, one
# thread (the 50 M city's wall less its solve; their threads are not measured).
# Fitted on 2026-12-25: every run within 20.0% (the rehearsal's 1,309 slabs +20%, the example
# block's one slab at 0.3 m -20%); the rehearsal and the city solved at solver patch level 7 or
# before, the example block at level 9 (on a day this machine ran its one-slab solves up to
# 0.79x the time of level 8's day: machine and level are mixed); one client at 2 threads
# 1.415x one thread (39.2 s against 27.7 s).
CLIENT_SECONDS_PER_SLAB = 0.5927
CLIENT_SECONDS_PER_PADDED_CELL = 38.58e-6
CLIENT_SECONDS_PER_PADDED_POINT = 14.57e-6
CLIENT_SERIAL_FRACTION = 0.414
SERVER_SECONDS_PER_COVERED_CELL = 100.6e-6
SERVER_SECONDS_PER_BOUNDARY = 36.85e-3
DIST_SECONDS_PER_POINT = 9.584e-6
# A finished chunk waits for the merge as its untrimmed surface: per triangle about half a
# vertex (3 float64 + a float64 density + a bool + 3 uint8 colours) and 3 int64 indices; with
# a work directory only its densities wait in memory (half a vertex's float64).
HELD_BYTES_PER_TRIANGLE = 0.5 * (24 + 8 + 1 + 3) + 24
HELD_BYTES_PER_TRIANGLE_KEPT = 0.5 * 8


@dataclass(frozen=True)
class ChunkCost:
    points: int
    covered_area: float      # x-y area of the store cells with points under the padded box
    surface_cells: float
    peak_rss: float          # bytes
    triangles: float
    seconds: float

    def as_dict(self) -> dict:
        return {"points": self.points, "covered_area": round(self.covered_area, 3),
                "surface_cells": round(self.surface_cells), "peak_rss_bytes": round(self.peak_rss),
                "triangles": round(self.triangles), "seconds": round(self.seconds, 2)}


def covered_cells(box: Box, meta, counts: np.ndarray) -> tuple[int, int]:
    """(points, store cells holding points) under ``box``, from the per-cell point counts
    (row-major, cell_shape[0] across)."""
    cells = cell_block(box, meta)
    if cells is None:
        return 0, 0
    ix0, ix1, iy0, iy1 = cells
    ncx, ncy = meta.cell_shape
    block = counts.reshape(ncy, ncx)[iy0:iy1 + 1, ix0:ix1 + 1]
    return int(block.sum()), int(np.count_nonzero(block))


def refined_cells(points, covered_area, cell: float, cells_per_point: float = CELLS_PER_POINT):
    """S of the module docstring; numbers or arrays (0 where there are no points or area)."""
    points = np.asarray(points, dtype=float)
    surface = np.asarray(covered_area, dtype=float) / cell ** 2
    has = (points > 0) & (surface > 0)
    refined = np.where(has, surface / (1.0 + surface / np.where(has, cells_per_point * points,
                                                                 1.0)), 0.0)
    return float(refined) if refined.ndim == 0 else refined


def cell_seconds(counts: np.ndarray, store_cell: float, cell: float) -> np.ndarray:
    """Predicted seconds of each store cell's points alone (counts per cell, any shape): the
    weights of ``--split cost``. Per cell the saturation is that cell's own, so sums over a
    chunk slightly overstate its sparse parts; the split only needs their order of size."""
    counts = np.asarray(counts, dtype=float)
    return (SECONDS_PER_POINT * counts
            + SECONDS_PER_CELL * refined_cells(counts, store_cell ** 2, cell))


def predict(points: int, covered_area: float, cell: float) -> ChunkCost:
    surface = refined_cells(points, covered_area, cell)
    return ChunkCost(points, covered_area, surface,
                     RSS_BASE + RSS_PER_POINT * points + RSS_PER_CELL * surface,
                     TRIANGLES_PER_CELL * refined_cells(points, covered_area, cell,
                                                        TRIANGLE_CELLS_PER_POINT),
                     SECONDS_PER_POINT * points + SECONDS_PER_CELL * surface)


def chunk_costs(meta, offsets: np.ndarray, chunks, cell: float) -> list[ChunkCost]:
    """The predicted cost of every chunk (its padded box), from the cell index."""
    counts = np.diff(offsets)
    out = []
    for chunk in chunks:
        points, cells = covered_cells(chunk.padded, meta, counts)
        out.append(predict(points, cells * meta.cell_size ** 2, cell))
    return out


def slabs_for_memory(surface_cells: float, points: float,
                     slab_memory: float = SLAB_MEMORY) -> int:
    """The fewest slabs whose largest keeps a client within ``slab_memory`` bytes (at least
    one; a budget below the client's fixed part gives one slab per 1% of it above)."""
    room = max(slab_memory - CLIENT_BASE, 0.01 * CLIENT_BASE)
    whole = CLIENT_PER_POINT * points + CLIENT_PER_SURFACE_CELL * surface_cells
    if whole <= room:
        return 1
    return max(2, math.ceil(SLAB_IMBALANCE * whole / room))


def slabs_for_parallelism(surface_cells: float) -> int:
    """Slabs of about PARALLEL_SLAB_CELLS surface cells: the count nearest (in ratio) to that
    among those that deal out evenly over 1, 2, 4 and 8 ranks, a power of two up to
    EVEN_DEAL and a multiple of it beyond (5 slabs dealt 3/2 over 2 ranks took 1.2x the time
    of 2 on the example block). Neighbouring counts differ by at most 2x, so a slab holds
    within sqrt(2) of that many cells whatever the problem's size (weak scaling: the largest
    power of two at most the count let slabs grow to twice it, 8 slabs of 365,000 cells for
    8 copies of the example where 4 copies had 8 of 183,000, and their clients 1.9x the
    memory); from 2 x EVEN_DEAL within 1.25x (a power of two took the 20 M city's 23 slabs'
    worth to 32, and each slab costs its padding: 24 slabs solved in 0.89-0.95x the time of
    32, their clients 1.13x the memory). At least MIN_SLABS, so that even a small block keeps
    two ranks busy (PoissonRecon's client took 35.0 s for one slab of the example and 35.9 s
    for two)."""
    wanted = max(surface_cells / PARALLEL_SLAB_CELLS, 1.0)
    if wanted <= EVEN_DEAL:
        below = 1 << math.floor(math.log2(wanted))
        above = 2 * below
    else:
        below = EVEN_DEAL * math.floor(wanted / EVEN_DEAL)
        above = below + EVEN_DEAL
    nearest = below if wanted / below <= above / wanted else above
    return max(MIN_SLABS, nearest)


def solve_client_peak(surface_cells: float, points: float, slabs: int) -> float:
    """Predicted peak of a distributed-solve client: the largest of the ``slabs`` slabs that
    share the cube's ``surface_cells`` and ``points`` (the solver balances them by points, in
    whole partitions), whichever number of slabs the client solves (one at a time)."""
    share = (CLIENT_PER_POINT * points + CLIENT_PER_SURFACE_CELL * surface_cells) / max(slabs, 1)
    return CLIENT_BASE + share * (SLAB_IMBALANCE if slabs > 1 else 1.0)


def partition_cells(surface_cells: float, lattice_depth: int, partition_depth: int) -> float:
    """The cells of the partition depth that the surface crosses: its finest cells (of the
    octree's ``lattice_depth``) gathered 4^(difference) to one, as an aerial surface is."""
    return surface_cells / 4.0 ** max(lattice_depth - partition_depth, 0)


def solve_server_peak(surface_cells: float, lattice_depth: int, partition_depth: int,
                      slabs: int, points: float) -> float:
    """Predicted peak of the distributed solve's server (SERVER_* above) for ``slabs`` slabs
    of ``points`` over 2^``partition_depth`` partitions of the octree of ``lattice_depth``:
    its coarse solve's, or its load balance's where that is more."""
    coarse = server_peak_of_cells(partition_cells(surface_cells, lattice_depth,
                                                  partition_depth), partition_depth, slabs)
    largest = SLAB_IMBALANCE * points / max(slabs, 1)
    return max(coarse, SERVER_BASE + load_balance_peak(2 ** partition_depth, slabs, largest))


def load_balance_peak(partitions: int, slabs: int, largest_slab_points: float) -> float:
    """The bytes the server's load balance holds at most (BALANCE_* above): a bound."""
    slabs = min(max(slabs, 1), partitions)
    states = slabs * (partitions - slabs + 1)
    bits = max(int(math.ceil(largest_slab_points)).bit_length(), 1)
    return states * ((bits + 1) * BALANCE_BYTES_PER_NODE + BALANCE_BYTES_PER_STATE)


def server_peak_of_cells(covered_cells: float, partition_depth: int, slabs: int) -> float:
    """The server's predicted peak from the x-y cells of the partition depth that the surface
    covers (counted, or estimated by partition_cells); the depth itself adds nothing more."""
    slabs = max(slabs, 1)
    return (SERVER_BASE + SERVER_PER_COVERED_CELL * covered_cells
            + SERVER_PER_SLAB_CELL * covered_cells / slabs)


def solving_rank_peaks(clients: list[int], client_peak: float,
                       server_peak: float = SERVER_PEAK) -> list[float]:
    """Each rank's predicted memory while the distributed solve runs, its processes counted:
    an idle rank, its client when it has slabs (``clients``: slabs per rank), and on rank 0
    the server. No grid changes it, nor the number of slabs a client solves."""
    return [RSS_BASE + (client_peak if n else 0.0) + (server_peak if r == 0 else 0.0)
            for r, n in enumerate(clients)]


def distributed_chunk_peaks(costs: list[ChunkCost], owners: list[int], n_ranks: int,
                            columns: list[int] | None = None) -> list[float]:
    """Each rank's predicted peak of its own process with the distributed solve (its solver
    processes apart), the largest of its three stages: its chunks' points held with the
    largest one's normals on top (the read), the surfaces of one column of its chunks cut
    from the slab meshes (the cut goes a column at a time, ``columns``: each chunk's column;
    None: one column; the cuts then wait on disk), and its largest chunk's surface trimmed
    (the finish). Nothing in it grows with the whole job."""
    columns = [0] * len(costs) if columns is None else columns
    points, largest, largest_cells = [0.0] * n_ranks, [0.0] * n_ranks, [0.0] * n_ranks
    column_cells: dict[tuple[int, int], float] = {}
    for cost, r, ix in zip(costs, owners, columns):
        points[r] += cost.points
        largest[r] = max(largest[r], cost.points)
        largest_cells[r] = max(largest_cells[r], cost.surface_cells)
        column_cells[r, ix] = column_cells.get((r, ix), 0.0) + cost.surface_cells
    cells = [max([c for (rank, _), c in column_cells.items() if rank == r], default=0.0)
             for r in range(n_ranks)]
    return [distributed_own_peak(p, big, c, one) if big else RSS_BASE  # no chunk: idle
            for p, big, c, one in zip(points, largest, cells, largest_cells)]


def distributed_own_peak(points: float, largest_points: float, column_cells: float,
                         largest_cells: float, constants=DIST_CONSTANTS) -> float:
    """A distributed rank's own peak (DIST_* above, or other ``constants`` in their order:
    for the fit) from its chunks' points, its largest chunk's points, the surface cells of
    its largest column of chunks and of its largest chunk."""
    (read_base, per_point, per_largest_point, after_read, per_column_cell, per_chunk_cell,
     per_cell) = constants
    read = read_base + per_point * points + per_largest_point * largest_points
    cut = after_read + per_column_cell * column_cells + per_chunk_cell * largest_cells
    finish = after_read + per_cell * largest_cells
    return max(read, cut, finish)


def distributed_rank_peaks(own: list[float], solving: list[float]) -> list[float]:
    """Each rank's predicted peak with the distributed solve: the larger of its memory while
    solving (solving_rank_peaks: with its client and, on rank 0, the server) and its own
    process's (``own``: distributed_chunk_peaks)."""
    return [max(peak, during) for peak, during in zip(own, solving)]


def rank_peaks(costs: list[ChunkCost], owners: list[int], n_ranks: int,
               held_per_triangle: float = HELD_BYTES_PER_TRIANGLE) -> list[float]:
    """Each rank's predicted peak: its chunks run one after the other in id order, each one's
    Poisson on top of what the chunks it finished before hold until the merge."""
    peaks = [0.0] * n_ranks
    held = [0.0] * n_ranks
    for i in range(len(costs)):
        r = owners[i]
        peaks[r] = max(peaks[r], costs[i].peak_rss + held[r])
        held[r] += held_per_triangle * costs[i].triangles
    return peaks


def thread_factor(threads: int) -> float:
    """A client's time at ``threads`` over its time at one (Amdahl's, CLIENT_SERIAL_FRACTION)."""
    f = CLIENT_SERIAL_FRACTION
    return f + (1.0 - f) / max(threads, 1)


def client_seconds(slabs: int, padded_cells: float, padded_points: float,
                   threads: int = 1) -> float:
    """A client's predicted seconds for ``slabs`` slabs that read ``padded_cells`` surface cells
    and ``padded_points`` points in all (their padding's included)."""
    one = (CLIENT_SECONDS_PER_SLAB * slabs + CLIENT_SECONDS_PER_PADDED_CELL * padded_cells
           + CLIENT_SECONDS_PER_PADDED_POINT * padded_points)
    return one * thread_factor(threads)


def server_serial_seconds(covered_cells: float, slabs: int) -> float:
    """The server's predicted work while every client waits: its coarse solve over
    ``covered_cells`` x-y cells of the partition depth, and the boundaries' trees."""
    return (SERVER_SECONDS_PER_COVERED_CELL * covered_cells
            + SERVER_SECONDS_PER_BOUNDARY * max(slabs - 1, 0))
