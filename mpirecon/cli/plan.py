"""``mpirecon plan``: the plan of a run printed (and as JSON, and drawn), before any point is
read."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import textwrap

from ..config import PoissonConfig, ReconstructionConfig
from ..errors import ConfigError
from ..geometry.grid import parse_grid
from ..planning.nodes import Nodes, plan_for_nodes
from ..planning.plan import RunPlan, choose_grid, make_plan
from ..store.filters import without_z_outliers
from ..store.format import read_cell_offsets, read_meta
from ..store.tiled import tiled_survey
from .args import memory, number, positive_int
from .flags import add_config_flags
from .summary import LISTED_RANKS, LISTED_ROWS, WIDTH, figures, rows_to_show


def run(args) -> None:
    plan_cli(args)


def format_plan(plan: RunPlan, config: ReconstructionConfig, limit: float | None,
                full: bool = False) -> str:
    """The plan as text: a row per chunk and the ranks' figures, summarised past a screen
    (cli/summary.py) unless ``full``."""
    listed_rows, listed_ranks = (10**9, 10**9) if full else (LISTED_ROWS, LISTED_RANKS)
    lines = [f"grid {config.grid[0]}x{config.grid[1]} ({config.split}), {len(plan.chunks)} "
             f"chunks on "
             f"{plan.n_ranks} ranks, finest cell {plan.cell:.4g} "
             f"({config.poisson.effective_depth_rule}), predicted by mpirecon.costmodel",
             f"{'chunk':>5} {'ix,iy':>6} {'rank':>4} {'points':>10} {'peak MB':>8} "
             f"{'triangles':>10} {'seconds':>8}"]
    shown, left_out = rows_to_show([c.seconds for c in plan.costs], listed_rows)
    for i in shown:
        chunk, owner, cost = plan.chunks[i], plan.owners[i], plan.costs[i]
        lines.append(f"{chunk.id:>5} {f'{chunk.ix},{chunk.iy}':>6} {owner:>4} {cost.points:>10} "
                     f"{cost.peak_rss / 1e6:>8.0f} {cost.triangles:>10.0f} "
                     f"{cost.seconds:>8.1f}")
    if left_out:
        lines.append(f"  (the {len(shown)} slowest chunks of {len(plan.chunks)}; every chunk "
                     "and rank: --json FILE or --full)")
    busy = plan.busy_seconds
    if plan.solve is not None:
        solve = plan.solve
        shares = solve["slabs_per_rank"]
        lines.append(f"distributed solve: {solve['slabs']} slabs along {solve['slab_axis']} "
                     f"over 2^{solve['partition_depth']} partitions ({solve['partition_files']} "
                     f"partition files), about {solve['surface_cells']:.3g} surface cells; "
                     f"slabs per rank's client {min(shares)} to {max(shares)}, one at a time; "
                     f"a slab may take {solve['slab_memory_bytes'] / 1e9:.2f} GB")
        lines.append(f"  each process holds: a client about "
                     f"{solve['client_peak_bytes'] / 1e6:.0f} MB (its largest slab) beside "
                     f"its rank, the server about "
                     f"{solve['server_peak_bytes'] / 1e6:.0f} MB (it may take "
                     f"{solve['server_memory_bytes'] / 1e9:.2f} GB) beside rank 0; a rank "
                     f"and its processes together up to "
                     f"{solve['solving_peak_bytes'] / 1e6:.0f} MB while solving")
        lines.append("  the chunks' peaks and seconds are Open3D's (the cut, from the slab "
                     "files that reach a rank's chunks, stays below those peaks); with their "
                     f"padding the clients read x{solve['padded_over_own']:.2f} the points")
    else:
        lines.append("chunk by chunk (Open3D's Poisson)" if config.method == "poisson"
                     else f"chunk by chunk ({config.method})")
    ranks = [f"rank {r}" for r in range(plan.n_ranks)]
    lines.append("per rank: peak " + figures([p / 1e6 for p in plan.rank_peaks], ranks, "MB",
                                             listed=listed_ranks))
    lines.append("  busy " + figures(busy, ranks, "s (one thread)", fmt="{:.1f}",
                                     listed=listed_ranks)
                 + f"; makespan / mean busy {max(busy) / max(sum(busy) / len(busy), 1e-9):.2f}")
    total = sum(c.triangles for c in plan.costs)
    lines.append(f"total: {sum(c.points for c in plan.costs)} points read, about {total:.3g} "
                 f"triangles before trimming, {sum(busy):.0f} CPU s")
    if limit is not None and math.isfinite(limit):
        verdict = "fits" if plan.largest_peak <= limit else "does NOT fit"
        lines.append(f"largest rank peak {plan.largest_peak / 1e9:.2f} GB {verdict} "
                     f"{limit / 1e9:.2f} GB per rank")
    return "\n".join(wrapped(line) for line in lines)


def wrapped(line: str, width: int = WIDTH) -> str:
    """A line of prose folded to ``width``, its continuations indented under its start."""
    if len(line) <= width:
        return line
    indent = " " * (len(line) - len(line.lstrip()) + 2)
    return "\n".join(textwrap.wrap(line, width, subsequent_indent=indent))


def plan_cli(args) -> None:
    """``mpirecon plan``: print the plan (and write its JSON and picture on request)."""
    meta = read_meta(args.store)
    # what reconstruct's --solver auto picks where the programs are built: the distributed
    # solve, unless the run keeps a work directory
    solver = args.solver if args.solver != "auto" else (
        "open3d" if args.with_workdir else "distributed")
    config = ReconstructionConfig(
        grid=parse_grid(args.grid) if args.grid else (1, 1), overlap=args.overlap,
        split=args.split,
        poisson=PoissonConfig(depth=args.depth, resolution=args.resolution, solver=solver,
                              slabs=args.solver_slabs,
                              slab_memory=args.solver_slab_memory,
                              server_memory=args.solver_server_memory)).validate()
    meta, _ = without_z_outliers(meta, config.filters)  # as reconstruct plans it, by default
    survey = None
    if args.tile_to is not None and args.plot:
        raise ConfigError("--plot draws the store's own points: not with --tile-to")
    if args.tile_to is not None:
        survey = tiled_survey(meta, read_cell_offsets(meta), args.tile_to)
        print(format_survey(survey, meta))
    if args.nodes is not None:
        node_plan = plan_for_nodes(meta, config, node_budget(args, solver), survey,
                                   kept=args.with_workdir)
        config = dataclasses.replace(config, grid=node_plan.grid, threads=node_plan.threads)
        print(format_node_plan(node_plan, args.resolution))
        _outputs(args, meta, config, node_plan.plan, solver, node_plan)
        return
    limit = args.max_memory_per_rank
    if limit is not None:
        grid, plan = choose_grid(meta, config, args.ranks, limit, kept=args.with_workdir,
                                 survey=survey)
        config = dataclasses.replace(config, grid=grid)
        print(f"chosen: --grid {grid[0]}x{grid[1]} (the fewest chunks that fit "
              f"{limit / 1e9:.2f} GB per rank on {args.ranks} ranks)")
    else:
        plan = make_plan(meta, config, args.ranks, kept=args.with_workdir, survey=survey)
    print(format_plan(plan, config, limit, full=args.full))
    _outputs(args, meta if survey is None else survey.meta, config, plan, solver)


def _outputs(args, meta, config, plan: RunPlan, solver: str, node_plan=None) -> None:
    """The plan's JSON and picture, where asked for."""
    if args.json:
        nodes = None if node_plan is None else {
            "nodes": node_plan.nodes.count, "memory_per_node": node_plan.nodes.memory,
            "cores_per_node": node_plan.nodes.cores,
            "ranks_per_node": node_plan.ranks_per_node, "threads": node_plan.threads,
            "node_peaks": node_plan.node_peaks, "seconds": node_plan.seconds,
            "tried": node_plan.tried}
        with open(args.json, "w") as fh:
            json.dump({"grid": f"{config.grid[0]}x{config.grid[1]}", "ranks": plan.n_ranks,
                       "cell": plan.cell, "rank_peaks": plan.rank_peaks,
                       "rank_busy_seconds": plan.busy_seconds,
                       "solver": solver, "distributed_solve": plan.solve, "per_node": nodes,
                       "chunks": [dict(id=c.id, ix=c.ix, iy=c.iy, rank=o, **cost.as_dict())
                                  for c, o, cost in zip(plan.chunks, plan.owners,
                                                        plan.costs)]}, fh, indent=1)
    if args.plot:
        from ..output.pictures import plot_plan

        plot_plan(meta, plan, args.plot)
        print(f"wrote {args.plot}")


def node_budget(args, solver: str) -> Nodes:
    """The nodes of ``--nodes``: their memory and cores, checked."""
    if solver != "distributed":
        raise ConfigError("--nodes plans the distributed solve (--solver distributed or auto, "
                          "without --with-workdir)")
    if args.memory_per_node is None:
        raise ConfigError("--nodes needs --memory-per-node (each node's memory, 17GB)")
    if args.resolution is None:  # with --depth the cell would follow each layout's chunks
        raise ConfigError("--nodes compares layouts at one finest cell: give --resolution")
    cores = args.cores_per_node or os.cpu_count() or 1
    if args.nodes < 1 or cores < 1 or not args.memory_per_node > 0:
        raise ConfigError("--nodes, --cores-per-node and --memory-per-node must be positive")
    return Nodes(args.nodes, args.memory_per_node, cores)


def format_survey(survey, store) -> str:
    nx, ny = survey.copies
    meta = survey.meta
    return wrapped(f"planned: {meta.point_count:,} points, {nx}x{ny} mirrored copies of the "
                   f"store's {store.point_count:,} ({meta.bbox[3] - meta.bbox[0]:.0f} m by "
                   f"{meta.bbox[4] - meta.bbox[1]:.0f} m), indexed in cells of "
                   f"{meta.cell_size:.3g} m ({survey.merge} x {survey.merge} of the store's: "
                   f"they cover x{survey.covered_ratio:.3f} its ground)")


def format_node_plan(node_plan, resolution: float) -> str:
    """The layouts tried, the one chosen, each node's memory and the time, phase by phase."""
    nodes, seconds, solve = node_plan.nodes, node_plan.seconds, node_plan.plan.solve
    lines = [f"{nodes.count} nodes of {nodes.cores} cores and {nodes.memory / 1e9:.2f} GB: "
             "the layouts tried (each client given what its node leaves it)",
             f"{'ranks/node':>10} {'threads':>7} {'grid':>7} {'slabs':>5} {'2^p':>3} "
             f"{'client MB':>9} {'node GB':>8} {'seconds':>7} fits"]
    for t in node_plan.tried:
        if "grid" not in t:
            lines.append(f"{t['ranks_per_node']:>10} {t['threads']:>7}  {t['why']}")
            continue
        lines.append(f"{t['ranks_per_node']:>10} {t['threads']:>7} {t['grid']:>7} "
                     f"{t['slabs']:>5} {t['partition_depth']:>3} {t['client_mb']:>9} "
                     f"{t['largest_node_gb']:>8.2f} {t['seconds']:>7} "
                     f"{'yes' if t['fits'] else 'no'}")
    peaks = node_plan.node_peaks
    rest = peaks[1:] or peaks
    lines += [f"chosen: {node_plan.ranks_per_node} ranks a node ({node_plan.plan.n_ranks} "
              f"ranks), --threads {node_plan.threads}, --grid {node_plan.grid[0]}x"
              f"{node_plan.grid[1]}; {solve['slabs']} slabs over 2^{solve['partition_depth']} "
              f"partitions, {seconds['busy_clients']} clients busy",
              f"memory per node: the first (with the server) {peaks[0] / 1e9:.2f} GB, the "
              f"others up to {max(rest) / 1e9:.2f} GB, of {nodes.memory / 1e9:.2f} GB",
              f"time, predicted: the ranks' own stages {seconds['ranks']:.0f} s (one thread) + "
              f"the busiest client {seconds['clients']:.0f} s ({max(solve['slabs_per_rank'])} "
              f"slabs at {node_plan.threads} threads) + the server's serial work "
              f"{seconds['server']:.0f} s = {seconds['total']:.0f} s (3D Tiles not counted)",
              f"run it: mpirun -n {node_plan.plan.n_ranks} --map-by "
              f"ppr:{node_plan.ranks_per_node}:node mpirecon reconstruct STORE -o MESH "
              f"--grid {node_plan.grid[0]}x{node_plan.grid[1]} --threads {node_plan.threads} "
              f"--resolution {resolution:g} --solver-slabs {solve['slabs']}"]
    return "\n".join(wrapped(line) for line in lines)


def add_parser(sub, common) -> None:
    """The ``plan`` subcommand and its flags."""
    pla = sub.add_parser("plan", parents=[common],
                         help="predict per chunk its points, peak memory, triangles and time; "
                              "choose the grid for a memory per rank")
    pla.add_argument("store", help="point store (HDF5)")
    where = pla.add_mutually_exclusive_group()
    where.add_argument("--grid", default=None, help="chunks along x and y, NXxNY")
    where.add_argument("--max-memory-per-rank", type=memory, default=None, metavar="SIZE",
                       help="choose the grid with the fewest chunks that fits SIZE per rank")
    add_config_flags(pla, ("--depth", "--resolution", "--split", "--overlap"))
    pla.add_argument("--ranks", type=positive_int, default=1,
                     help="ranks to plan for (default 1)")
    pla.add_argument("--with-workdir", action="store_true",
                     help="plan for a run with --workdir (finished chunks wait on disk, so a "
                          "rank needs its largest chunk's memory, not the sum)")
    add_config_flags(pla, ("--solver", "--solver-slabs", "--solver-slab-memory",
                           "--solver-server-memory", "--solver-axis"))
    where.add_argument("--nodes", type=positive_int, default=None,
                       help="plan per node: choose the ranks a node runs, their threads, the "
                            "grid and the slabs so that every node fits --memory-per-node")
    pla.add_argument("--memory-per-node", type=memory, default=None, metavar="SIZE",
                     help="with --nodes: each node's memory for the job (17GB)")
    pla.add_argument("--cores-per-node", type=positive_int, default=None,
                     help="with --nodes: each node's cores (default: this machine's)")
    pla.add_argument("--tile-to", type=number, default=None, metavar="POINTS",
                     help="plan a survey like the store's, tiled in mirrored copies to this "
                          "many points (1.18e9: the reference job), before any exists")
    pla.add_argument("--json", default=None,
                     help="also write the plan as JSON here (every chunk and rank)")
    pla.add_argument("--full", action="store_true",
                     help="print every chunk and every rank's figures (by default a plan "
                          f"past {LISTED_ROWS} chunks or {LISTED_RANKS} ranks is summarised: "
                          "min, median, max and the worst by name)")
    pla.add_argument("--plot", default=None, metavar="PNG",
                     help="draw the chunk grid over the point density, each chunk coloured by "
                          "its predicted cost and labelled with its rank")
