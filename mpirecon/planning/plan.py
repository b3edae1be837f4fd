"""The plan of a run, made on rank 0 from the store's attributes and cell index before any
point is read: the chunks, their predicted costs (costmodel), which rank owns each, the one
Poisson lattice and support radius, and whether the largest chunk fits the memory per rank.
``mpirecon plan`` prints it; ``reconstruct`` refuses a plan that does not fit (unless forced).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass

import numpy as np

from ..config import ReconstructionConfig, refusal
from ..errors import ConfigError
from ..geometry.grid import (
    Box,
    Chunk,
    assign_chunks,
    assign_columns,
    balanced_lines,
    chunk_line,
    grid_lines,
    make_grid,
)
from ..poissonrecon.slabs import (
    MAX_PARTITION_DEPTH,
    SLAB_PADDING,
    clients_of_rank,
    most_slabs_for_files,
    padded_over_own,
    partition_files,
    slab_axis,
    slab_layout,
    solver_lattice,
    spanned_partitions,
)
from ..store.filters import duplicate_tolerance
from ..store.format import read_cell_offsets, run_cell_counts
from ..store.reader import sample_spacing
from ..surface.lattice import lattice_cell
from ..surface.trim import auto_support_radius
from .costmodel import (
    CLIENT_BASE,
    HELD_BYTES_PER_TRIANGLE,
    HELD_BYTES_PER_TRIANGLE_KEPT,
    RSS_BASE,
    SERVER_MEMORY,
    SERVER_PEAK,
    SLAB_MEMORY,
    ChunkCost,
    cell_seconds,
    chunk_costs,
    covered_cells,
    distributed_chunk_peaks,
    distributed_rank_peaks,
    rank_peaks,
    slabs_for_memory,
    slabs_for_parallelism,
    solve_client_peak,
    solve_server_peak,
    solving_rank_peaks,
)

log = logging.getLogger(__name__)

# the clients reading more than this many times the survey's points (their slabs' padding):
# the plan warns that its models, which count a slab's own points, do not see it
PADDED_WARNING = 3.0


@dataclass
class RunPlan:
    chunks: list[Chunk]          # the chunks this run processes
    owners: list[int]            # rank of each
    costs: list[ChunkCost]       # predicted, of each
    rank_peaks: list[float]      # predicted peak RSS of each rank (bytes)
    n_ranks: int
    cell: float                  # finest Poisson cell (or the point spacing: bpa, alpha)
    origin: tuple                # the lattice's origin, the same for all chunks
    support: float               # the support radius, the same for all chunks
    spacing: float | None        # the store's 3-D point spacing (bpa, alpha)
    spacing_xy: float            # ... and its x-y spacing (spacing.py)
    lines: tuple                 # the grid lines (xs, ys), borders included; ys 2-D for k-d
    solve: dict | None = None    # the distributed solve: its slabs, a client's predicted peak
    duplicates: float = 0.0      # points closer than this to an earlier one are left out
    # the distributed solve's ranks apart: each one's own process (its read, cut and finish)
    # and each one with its solver processes while they solve (these are not at once)
    own_peaks: list[float] | None = None
    solving_peaks: list[float] | None = None

    def per_rank(self) -> list[list[Chunk]]:
        return [[c for c, o in zip(self.chunks, self.owners) if o == r]
                for r in range(self.n_ranks)]

    @property
    def solve_layout(self) -> tuple | None:
        """(slabs, partition depth) of the distributed solve, or None."""
        return (self.solve["slabs"], self.solve["partition_depth"]) if self.solve else None

    @property
    def largest_peak(self) -> float:
        return max(self.rank_peaks, default=0.0)

    @property
    def busy_seconds(self) -> list[float]:
        """Each rank's predicted seconds (one thread): the sum over its chunks."""
        busy = [0.0] * self.n_ranks
        for owner, cost in zip(self.owners, self.costs):
            busy[owner] += cost.seconds
        return busy


def make_plan(meta, config: ReconstructionConfig, n_ranks: int, selected=None,
              memory_limit: float | None = None, force: bool = False,
              kept: bool = False, survey=None) -> RunPlan:
    """The plan for ``n_ranks``; with ``selected`` (chunk ids) only those chunks; ``kept``: the
    run has a work directory (finished surfaces wait there, not in memory). With
    ``memory_limit`` (bytes per rank) a Poisson plan that does not fit is refused (check_memory)
    from the cell index alone, before the point spacing is sampled from the store. ``survey``:
    a store.tiled.TiledSurvey planned instead of ``meta``'s store (its spacing is the store's).
    """
    planned, offsets = planned_survey(meta, survey)
    plan = index_plan(planned, config, n_ranks, offsets, selected, kept, memory_limit)
    warn_about_the_solve(plan, config, memory_limit)
    if memory_limit is not None:
        check_memory(plan, memory_limit, force, config.method)
    return with_support(plan, meta, config)


def warn_about_the_solve(plan: RunPlan, config: ReconstructionConfig,
                         memory_limit: float | None = None) -> None:
    """Warn where the distributed solve's layout leaves a process more than it may take, or
    its slabs so thin that their padding reads many times the survey."""
    if (plan.solve and config.poisson.slabs is None and config.poisson.slab_memory is None
            and plan.solve["slab_memory_bytes"] < SLAB_MEMORY):
        log.warning("a slab may take %.2f GB, not %.2f GB: what %.2f GB per rank leaves beside "
                    "a rank and the server; the slabs (%d) then follow the memory per rank "
                    "(--solver-slab-memory fixes them)", plan.solve["slab_memory_bytes"] / 1e9,
                    SLAB_MEMORY / 1e9, memory_limit / 1e9, plan.solve["slabs"])
    if plan.solve and plan.solve["client_peak_bytes"] > plan.solve["slab_memory_bytes"]:
        log.warning("each of the distributed solve's clients may take %.2f GB, more than the "
                    "%.2f GB a slab may take: %s", plan.solve["client_peak_bytes"] / 1e9,
                    plan.solve["slab_memory_bytes"] / 1e9, _why_slabs_too_few(plan, config))
    if plan.solve and plan.solve["padded_over_own"] > PADDED_WARNING:
        log.warning("the %d slabs are thin: with the %d partitions each client reads on each "
                    "side, the clients read %.1f times the survey's points, which the clients' "
                    "memory predicted here does not count (docs/limitations.md); fewer slabs "
                    "(--solver-slabs, a larger --solver-slab-memory) pad less",
                    plan.solve["slabs"], SLAB_PADDING, plan.solve["padded_over_own"])
    if plan.solve and plan.solve["server_peak_bytes"] > plan.solve["server_memory_bytes"]:
        log.warning("the distributed solve's server may take %.2f GB, more than the %.2f GB "
                    "it may take (--solver-server-memory): %d slabs over 2^%d partitions cost "
                    "it that (fewer slabs, --solver-slabs, cost it less)",
                    plan.solve["server_peak_bytes"] / 1e9,
                    plan.solve["server_memory_bytes"] / 1e9, plan.solve["slabs"],
                    plan.solve["partition_depth"])


def planned_survey(meta, survey):
    """(meta, cell index) of the survey planned: the store's, or the tiled one's."""
    if survey is None:
        return meta, read_cell_offsets(meta)
    return survey.meta, survey.offsets


def _why_slabs_too_few(plan: RunPlan, config: ReconstructionConfig) -> str:
    if config.poisson.slabs is not None:
        return f"--solver-slabs {config.poisson.slabs} asks for that"
    if plan.solve["slab_memory_bytes"] <= CLIENT_BASE * 1.01:
        return f"a client takes about {CLIENT_BASE / 1e9:.2f} GB whatever its slab"
    # the layout gave fewer slabs than the memory asked for: the partitions can go no deeper,
    # or the server's memory stopped them deepening
    if plan.solve["partition_depth"] >= MAX_PARTITION_DEPTH:
        return (f"{plan.solve['slabs']} slabs over 2^{MAX_PARTITION_DEPTH} partitions, the "
                "solver's most, are the most the data spans")
    return (f"{plan.solve['slabs']} slabs over 2^{plan.solve['partition_depth']} partitions "
            "are the most the layout allows (the server solves the whole space down to the "
            "partitions' depth within the "
            f"{plan.solve['server_memory_bytes'] / 1e9:.2f} GB it may take: a larger "
            "--solver-server-memory gives more; docs/performance.md, \"Projection to 1.18 "
            "billion points\")")


def index_plan(meta, config, n_ranks, offsets, selected=None, kept=False,
                memory_limit=None) -> RunPlan:
    """The plan from the cell index: chunks, cell, costs, owners, peaks (no support radius).
    ``memory_limit``: bytes per rank, which bounds the distributed solve's slabs."""
    uniform = make_grid(meta.bbox_xy, config.grid[0], config.grid[1], config.overlap)
    # one Poisson lattice for all chunks: --resolution, or --depth for the largest chunk (of
    # the uniform grid: the cell must not depend on the split, whose lines depend on the cell)
    z_range = meta.bbox[5] - meta.bbox[2]
    extent = max(max(c.padded.width, c.padded.height, z_range) for c in uniform)
    cell = lattice_cell(extent, config)
    lines = grid_lines_for(meta, config, offsets, cell)
    chunks = make_grid(meta.bbox_xy, config.grid[0], config.grid[1], config.overlap, lines)
    mine = chunks if selected is None else select_chunks(chunks, selected)
    spacing = None
    if config.method != "poisson":  # no lattice: seams and welds scale with the point spacing
        spacing = sample_spacing(meta, dims=3)
        cell = spacing if spacing > 0 else cell
    costs = chunk_costs(meta, offsets, mine, cell)
    distributed = config.method == "poisson" and config.poisson.solver == "distributed"
    seconds = [c.seconds for c in costs]
    # the distributed solve's mesh comes back in slabs along the data's longer side: each
    # rank a run of the columns (or rows) across it
    axis = slab_axis(meta.bbox, config.poisson.slab_axis)
    owners = (assign_columns(mine, seconds, n_ranks, axis) if distributed
              else assign_chunks(seconds, n_ranks))
    held = HELD_BYTES_PER_TRIANGLE_KEPT if kept else HELD_BYTES_PER_TRIANGLE
    peaks = rank_peaks(costs, owners, n_ranks, held)
    origin = (meta.bbox[0], meta.bbox[1], meta.bbox[2])
    solve = own = solving = None
    if distributed:
        own = distributed_chunk_peaks(costs, owners, n_ranks,
                                      [chunk_line(c, axis) for c in mine])
        solving, solve = _distributed_peaks(meta, config, n_ranks, offsets, cell, origin,
                                            memory_limit, axis)
        peaks = distributed_rank_peaks(own, solving)
    return RunPlan(mine, owners, costs, peaks, n_ranks, cell, origin, 0.0, spacing, 0.0, lines,
                   solve, own_peaks=own, solving_peaks=solving)


def _distributed_peaks(meta, config, n_ranks, offsets, cell, origin, memory_limit, axis):
    """The ranks' peaks while the distributed solve's processes run, and its layout: its
    slabs (--solver-slabs, or from the surface's cells and the memory a slab may take: never
    from the ranks) along ``axis`` (slabs.slab_axis), partition depth, each rank's share, what
    each process is predicted to hold."""
    lattice = solver_lattice(meta.bbox, cell, origin, config.poisson.scale)
    x0, y0, x1, y1 = meta.bbox_xy
    _, cells = covered_cells(Box(x0, y0, x1, y1, closed_x=True, closed_y=True), meta,
                             np.diff(offsets))
    surface = cells * meta.cell_size ** 2 / cell ** 2
    budget = slab_memory(config.poisson.slab_memory, memory_limit)
    base_depth = min(config.poisson.full_depth, lattice.depth)

    server_memory = config.poisson.server_memory or SERVER_MEMORY

    def server_fits(depth: int, slabs: int) -> bool:  # the partitions deepen no further
        return (solve_server_peak(surface, lattice.depth, depth, slabs, meta.point_count)
                <= server_memory)

    # enough slabs for the memory; more for many ranks, as far as the solver's partition
    # files allow (never counted from the ranks: the mesh must not depend on them)
    wanted = config.poisson.slabs or max(
        slabs_for_memory(surface, meta.point_count, budget),
        min(slabs_for_parallelism(surface),
            most_slabs_for_files(meta.bbox, lattice, base_depth, server_fits=server_fits,
                                 axis=axis)))
    slabs, depth = slab_layout(wanted, meta.bbox, lattice, base_depth, server_fits, axis)
    client = solve_client_peak(surface, meta.point_count, slabs)
    server = solve_server_peak(surface, lattice.depth, depth, slabs, meta.point_count)
    clients = [clients_of_rank(slabs, r, n_ranks) for r in range(n_ranks)]
    solving = solving_rank_peaks(clients, client, server)
    return (solving,
            {"slabs": slabs, "partition_depth": depth, "lattice_depth": lattice.depth,
             "slab_axis": "xy"[axis],
             "partition_files": partition_files(slabs, depth),
             "padded_over_own": round(padded_over_own(
                 spanned_partitions(meta.bbox, lattice, depth, axis), slabs), 3),
             "surface_cells": round(surface), "slabs_per_rank": clients,
             "slab_memory_bytes": round(budget), "server_memory_bytes": round(server_memory),
             "client_peak_bytes": round(client), "server_peak_bytes": round(server),
             "solving_peak_bytes": round(max(solving))})


def slab_memory(asked: float | None, memory_limit: float | None) -> float:
    """What a client may take for one slab: --solver-slab-memory, else SLAB_MEMORY, less where
    the memory per rank leaves less beside an idle rank and the server (rank 0 holds both).
    Only then do the slabs depend on the run's allocation: give --solver-slab-memory to fix
    them."""
    if asked is not None:
        return asked
    if memory_limit is None or not math.isfinite(memory_limit):
        return SLAB_MEMORY
    return min(SLAB_MEMORY, memory_limit - RSS_BASE - SERVER_PEAK)


def with_support(plan: RunPlan, meta, config) -> RunPlan:
    """The plan with the store's point spacing sampled (a tiled survey's is its store's), and
    the one support radius and duplicate tolerance set."""
    plan.spacing_xy = sample_spacing(meta)
    plan.duplicates = duplicate_tolerance(config.filters, plan.spacing_xy)
    support = config.poisson.support_radius
    if support is None:  # one support radius for all chunks: neighbours trim alike
        support = auto_support_radius(config.poisson.support_spacings, plan.spacing_xy,
                                      plan.cell)
    plan.support = support
    return plan


def grid_lines_for(meta, config: ReconstructionConfig, offsets, cell: float):
    """The grid lines of ``config.split``: evenly spaced, or a k-d split (grid.balanced_lines)
    at quantiles of the store's cells inside the run's extent (meta.bbox_xy, narrowed by
    --bbox), weighted by their points (balanced) or by their predicted seconds at this finest
    cell (cost)."""
    nx, ny = config.grid
    if config.split == "uniform":
        return grid_lines(meta.bbox_xy, nx, ny)
    cs = meta.cell_size
    weights = run_cell_counts(meta, offsets)  # (a --bbox run: the cells outside count none)
    if config.split == "cost":
        weights = cell_seconds(weights, cs, cell)
    return balanced_lines(weights, meta.cell_origin, cs, meta.bbox_xy, nx, ny)


def select_chunks(chunks, ids):
    bad = sorted(set(i for i in ids if not 0 <= i < len(chunks)))
    if bad:
        raise refusal(f"--chunks {','.join(map(str, bad))}: the grid has chunks 0 to "
                          f"{len(chunks) - 1} (id = row x columns + column)")
    wanted = set(ids)
    return [c for c in chunks if c.id in wanted]


def check_memory(plan: RunPlan, limit: float, force: bool, method: str) -> None:
    """Refuse (ConfigError) a Poisson plan whose busiest rank is predicted to need more than
    ``limit`` bytes, unless forced (then warn). The model is Poisson's; the other methods are
    not predicted."""
    if method != "poisson" or plan.largest_peak <= limit:
        return
    if plan.solve is not None and plan.solve["solving_peak_bytes"] > limit:
        message = _solving_too_big(plan, limit) + ", or --force"
        if not force:
            raise ConfigError(message)
        log.warning("--force: %s", message)
        return
    rank = max(range(plan.n_ranks), key=lambda r: plan.rank_peaks[r])
    biggest = max(range(len(plan.chunks)), key=lambda i: plan.costs[i].peak_rss)
    message = (f"the plan needs about {plan.largest_peak / 1e9:.2f} GB on rank {rank}, more "
               f"than the {limit / 1e9:.2f} GB per rank it may use (largest chunk "
               f"{plan.chunks[biggest].id}: {plan.costs[biggest].points} points, about "
               f"{plan.costs[biggest].triangles:.3g} triangles, "
               f"{plan.costs[biggest].peak_rss / 1e9:.2f} GB); use a finer --grid, a coarser "
               "--resolution or --depth, more ranks, --workdir (finished chunks then wait on "
               "disk; see 'mpirecon plan --max-memory-per-rank'), or --force")
    if not force:
        raise ConfigError(message)
    log.warning("--force: %s", message)


def warn_if_finer_than_the_data(plan: RunPlan, method: str) -> None:
    if method == "poisson" and plan.spacing_xy > 0 and plan.cell < 0.5 * plan.spacing_xy:
        largest = max(plan.costs, key=lambda c: c.triangles)
        log.warning("Poisson cell %.3g is finer than half the median point spacing %.3g: the "
                    "largest chunk would make about %.3g triangles and need about %.1f GB; "
                    "consider a coarser --resolution", plan.cell, plan.spacing_xy,
                    largest.triangles, largest.peak_rss / 1e9)


MEMORY = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*([kmgt]?)(i?)b?\s*$", re.IGNORECASE)


def parse_memory(text: str) -> float:
    """'4GB', '4G', '512MiB', '3.5e9' -> bytes (kB/MB/GB/TB decimal, KiB/MiB/GiB binary)."""
    try:
        return float(text)
    except ValueError:
        pass
    match = MEMORY.match(str(text))
    if not match:
        raise ConfigError(f"memory must look like 4GB, 512MB or 4GiB, got {text!r}")
    value, unit, binary = float(match.group(1)), match.group(2).lower(), match.group(3)
    power = " kmgt".index(unit) if unit else 0
    return value * (1024 if binary else 1000) ** power


def choose_grid(meta, config: ReconstructionConfig, n_ranks: int, limit: float,
                largest: int = 64, kept: bool = False, survey=None):
    """The grid with the fewest chunks (at least one per rank, cells of about square chunks)
    whose plan fits ``limit`` bytes per rank; (grid, plan), or ConfigError when none up to
    ``largest`` across does. ``survey``: as make_plan's."""
    import dataclasses

    store, (meta, offsets) = meta, planned_survey(meta, survey)  # the index once for all grids
    width, height = meta.bbox_xy[2] - meta.bbox_xy[0], meta.bbox_xy[3] - meta.bbox_xy[1]
    aspect = width / height if height > 0 else 1.0
    tried = set()
    for n in range(1, largest * largest + 1):  # n: chunks wanted
        nx = max(1, round(math.sqrt(n * aspect)))
        ny = max(1, math.ceil(n / nx))
        if (nx, ny) in tried or nx > largest or ny > largest or nx * ny < n_ranks:
            continue
        tried.add((nx, ny))
        candidate = dataclasses.replace(config, grid=(nx, ny))
        plan = index_plan(meta, candidate, n_ranks, offsets, kept=kept, memory_limit=limit)
        if plan.solve is not None and plan.solve["solving_peak_bytes"] > limit:
            raise ConfigError(_solving_too_big(plan, limit))
        if plan.largest_peak <= limit:
            return (nx, ny), with_support(plan, store, candidate)
    depth_note = (" (with --depth the cell shrinks with the chunks, so a finer grid needs as "
                  "much memory per chunk: give --resolution)" if config.poisson.resolution
                  is None else "")
    raise ConfigError(f"no grid up to {largest}x{largest} fits {limit / 1e9:.2f} GB per rank"
                      f"{depth_note}")


def _solving_too_big(plan: RunPlan, limit: float) -> str:
    return (f"the distributed solve alone needs about "
            f"{plan.solve['solving_peak_bytes'] / 1e9:.2f} GB on rank 0 ({plan.solve['slabs']} "
            f"slabs, a client of about {plan.solve['client_peak_bytes'] / 1e9:.2f} GB, the "
            f"server), more than the {limit / 1e9:.2f} GB per rank, whatever the grid: use "
            "more slabs (a smaller --solver-slab-memory, or --solver-slabs), a coarser "
            "--resolution or --depth, or --solver open3d")


