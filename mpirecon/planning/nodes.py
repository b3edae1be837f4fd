"""A plan made per node, not per rank: from a node's memory and cores, how many ranks each node
runs and how many threads each client takes, the grid, the slabs, each node's memory and the
time (``mpirecon plan --nodes N --memory-per-node SIZE --cores-per-node C``).

A node holds its ranks one after another (mpirun's default mapping by slot: ranks 0 to R-1 on
the first node) and, while the solve runs, their clients, and on the first node the server.
The ranks' own stages (read, cut, finish) and the solve are not at once, so a node's peak is
the larger of its ranks' own peaks summed and their peaks while solving summed
(costmodel.solving_rank_peaks). Each layout tried gives every client the memory its node
leaves (slab_memory_for_node), which sets the slabs; the grid is the one with the fewest chunks
whose every node fits. Of the layouts that fit, the fastest predicted is chosen (the time
model of costmodel: CLIENT_SECONDS_*, thread_factor, the server's serial work and the ranks'
own stages).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..errors import ConfigError
from ..poissonrecon.slabs import partition_files
from .costmodel import (
    DIST_SECONDS_PER_POINT,
    RSS_BASE,
    SERVER_PEAK,
    client_seconds,
    partition_cells,
    server_serial_seconds,
)
from .plan import RunPlan, index_plan, planned_survey, warn_about_the_solve, with_support

LARGEST_GRID = 128  # chunks across, at most, in the grids a node plan tries


@dataclass(frozen=True)
class Nodes:
    count: int
    memory: float  # bytes per node
    cores: int


@dataclass
class NodePlan:
    nodes: Nodes
    ranks_per_node: int
    threads: int                 # per rank (its client's while it solves)
    grid: tuple[int, int]
    plan: RunPlan
    node_peaks: list[float]      # bytes, each node's
    seconds: dict                # the predicted phases and their "total"
    tried: list[dict]            # every layout tried: what it would take, and whether it fits

    @property
    def largest_node(self) -> float:
        return max(self.node_peaks)


def node_peaks(plan: RunPlan, ranks_per_node: int) -> list[float]:
    """Each node's predicted peak: the larger of its ranks' own peaks summed and their peaks
    while solving (their clients and, on the first node, the server) summed."""
    own, solving = plan.own_peaks, plan.solving_peaks
    return [max(sum(own[first:first + ranks_per_node]),
                sum(solving[first:first + ranks_per_node]))
            for first in range(0, plan.n_ranks, ranks_per_node)]


def slab_memory_for_node(memory: float, ranks_per_node: int, server_memory: float) -> float:
    """What each client may take on a node of ``memory`` bytes running ``ranks_per_node`` ranks,
    idle while they solve, beside the server (which may take ``server_memory``)."""
    return (memory - ranks_per_node * RSS_BASE - server_memory) / ranks_per_node


def predicted_seconds(plan: RunPlan, points: float, threads: int) -> dict:
    """The distributed solve's run, phase by phase (seconds): the busiest rank's own stages
    (one thread), the busiest client's slabs at ``threads``, the server's serial work."""
    solve = plan.solve
    rank_points = [0.0] * plan.n_ranks
    for owner, cost in zip(plan.owners, plan.costs):
        rank_points[owner] += cost.points
    busy = sum(1 for n in solve["slabs_per_rank"] if n)
    per_slab = solve["padded_over_own"] / solve["slabs"]  # of the survey, a slab padded
    most = max(solve["slabs_per_rank"])
    phases = {
        "ranks": DIST_SECONDS_PER_POINT * max(rank_points),
        "clients": client_seconds(most, solve["surface_cells"] * per_slab * most,
                                  points * per_slab * most, threads),
        "server": server_serial_seconds(
            partition_cells(solve["surface_cells"], solve["lattice_depth"],
                            solve["partition_depth"]), solve["slabs"])}
    phases["total"] = sum(phases.values())
    phases["busy_clients"] = busy
    return phases


def plan_for_nodes(meta, config, nodes: Nodes, survey=None, kept: bool = False) -> NodePlan:
    """The fastest predicted layout whose every node fits ``nodes.memory``: ranks per node
    (each a distinct number of threads, cores // ranks), the grid and the slabs; ConfigError
    naming the closest when none does."""
    planned, offsets = planned_survey(meta, survey)
    tried, best = [], None
    for threads in range(1, nodes.cores + 1):
        per_node = nodes.cores // threads
        if per_node * (threads + 1) <= nodes.cores:  # the same ranks with more threads
            continue
        layout = _layout(planned, offsets, config, nodes, per_node, kept)
        if layout is None:
            tried.append({"ranks_per_node": per_node, "threads": threads, "fits": False,
                          "why": "no memory left for a client"})
            continue
        tried.append(layout["row"])
        if layout["row"]["fits"] and (best is None or layout["row"]["seconds"]
                                      < best["row"]["seconds"]):
            best = dict(layout, threads=threads, per_node=per_node)
    if best is None:
        raise ConfigError(_none_fits(nodes, tried))
    chosen = dataclasses.replace(config, grid=best["grid"], threads=best["threads"])
    warn_about_the_solve(best["plan"], best["config"])
    plan = with_support(best["plan"], meta, chosen)
    return NodePlan(nodes, best["per_node"], best["threads"], best["grid"], plan,
                    best["peaks"], best["seconds"], tried)


def _layout(meta, offsets, config, nodes: Nodes, per_node: int, kept: bool) -> dict | None:
    """_fewest_chunks with each client given what its node leaves beside the server: first
    the server's fixed part, then, where the node does not fit, the server's predicted peak
    of that layout; None where a node has nothing left for a client."""
    server, layout = SERVER_PEAK, None
    for _ in range(2):
        room = slab_memory_for_node(nodes.memory, per_node, server)
        if room <= 0:
            return layout
        layout = _fewest_chunks(meta, offsets, config, nodes, per_node, room, kept)
        if layout["row"]["fits"] or layout["plan"].solve["server_peak_bytes"] <= server:
            return layout
        server = layout["plan"].solve["server_peak_bytes"]
    return layout


def _fewest_chunks(meta, offsets, config, nodes: Nodes, per_node: int, room: float,
                   kept: bool) -> dict:
    """The grid with (about) the fewest chunks, at least one per rank, whose every node fits,
    by bisection over the chunks wanted (more chunks hold less per rank); its plan, peaks,
    seconds and a row for the table of layouts tried."""
    ranks = nodes.count * per_node
    poisson = config.poisson
    if poisson.slabs is None and poisson.slab_memory is None:
        poisson = dataclasses.replace(poisson, slab_memory=room)
    base = dataclasses.replace(config, poisson=poisson)
    width, height = meta.bbox_xy[2] - meta.bbox_xy[0], meta.bbox_xy[3] - meta.bbox_xy[1]
    aspect = width / height if height > 0 else 1.0

    def grid_for(n: int) -> tuple[int, int]:
        nx = min(LARGEST_GRID, max(1, round(math.sqrt(n * aspect))))
        return nx, min(LARGEST_GRID, max(1, math.ceil(n / nx)))

    def attempt(n: int) -> dict:
        grid = grid_for(n)
        candidate = dataclasses.replace(base, grid=grid)
        plan = index_plan(meta, candidate, ranks, offsets, kept=kept)
        peaks = node_peaks(plan, per_node)
        return {"grid": grid, "plan": plan, "peaks": peaks, "config": candidate,
                "fits": max(peaks) <= nodes.memory}

    lo, hi = ranks, LARGEST_GRID * LARGEST_GRID
    if grid_for(lo)[0] * grid_for(lo)[1] < ranks or lo > hi:
        raise ConfigError(f"{ranks} ranks need more chunks than a {LARGEST_GRID}x"
                          f"{LARGEST_GRID} grid has")
    found = attempt(hi)
    if found["fits"]:
        while lo < hi:  # the fewest chunks that fit: more chunks hold less per rank
            mid = (lo + hi) // 2
            trial = attempt(mid)
            if trial["fits"] and grid_for(mid)[0] * grid_for(mid)[1] >= ranks:
                found, hi = trial, mid
            else:
                lo = mid + 1
    threads = nodes.cores // per_node
    seconds = predicted_seconds(found["plan"], meta.point_count, threads)
    solve = found["plan"].solve
    row = {"ranks_per_node": per_node, "threads": threads,
           "grid": f"{found['grid'][0]}x{found['grid'][1]}", "slabs": solve["slabs"],
           "partition_depth": solve["partition_depth"],
           "partition_files": partition_files(solve["slabs"], solve["partition_depth"]),
           "client_mb": round(solve["client_peak_bytes"] / 1e6),
           "largest_node_gb": round(max(found["peaks"]) / 1e9, 2),
           "seconds": round(seconds["total"]), "fits": found["fits"]}
    return dict(found, seconds=seconds, row=row)


def _none_fits(nodes: Nodes, tried: list[dict]) -> str:
    sized = [t for t in tried if "largest_node_gb" in t]
    closest = min(sized, key=lambda t: t["largest_node_gb"], default=None)
    said = (f"; the closest, {closest['ranks_per_node']} ranks a node of {closest['threads']} "
            f"threads on a {closest['grid']} grid, needs {closest['largest_node_gb']:.2f} GB "
            "on its largest node" if closest else "")
    return (f"no layout fits {nodes.memory / 1e9:.2f} GB per node on {nodes.count} nodes of "
            f"{nodes.cores} cores{said}: use more nodes, a coarser --resolution or --depth, or "
            "more memory per node")
