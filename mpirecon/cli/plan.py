"""``mpirecon plan``: the plan of a run printed (and as JSON, and drawn), before any point is
read."""

from __future__ import annotations

import dataclasses
import json
import math
import textwrap

from ..config import PoissonConfig, ReconstructionConfig
from ..geometry.grid import parse_grid
from ..planning.plan import RunPlan, choose_grid, make_plan
from ..store.filters import without_z_outliers
from ..store.format import read_meta
from .args import memory, positive_int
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
    limit = args.max_memory_per_rank
    if limit is not None:
        grid, plan = choose_grid(meta, config, args.ranks, limit, kept=args.with_workdir)
        config = dataclasses.replace(config, grid=grid)
        print(f"chosen: --grid {grid[0]}x{grid[1]} (the fewest chunks that fit "
              f"{limit / 1e9:.2f} GB per rank on {args.ranks} ranks)")
    else:
        plan = make_plan(meta, config, args.ranks, kept=args.with_workdir)
    print(format_plan(plan, config, limit, full=args.full))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"grid": f"{config.grid[0]}x{config.grid[1]}", "ranks": args.ranks,
                       "cell": plan.cell, "rank_peaks": plan.rank_peaks,
                       "rank_busy_seconds": plan.busy_seconds,
                       "solver": solver, "distributed_solve": plan.solve,
                       "chunks": [dict(id=c.id, ix=c.ix, iy=c.iy, rank=o, **cost.as_dict())
                                  for c, o, cost in zip(plan.chunks, plan.owners,
                                                        plan.costs)]}, fh, indent=1)
    if args.plot:
        from ..output.pictures import plot_plan

        plot_plan(meta, plan, args.plot)
        print(f"wrote {args.plot}")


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
    pla.add_argument("--json", default=None,
                     help="also write the plan as JSON here (every chunk and rank)")
    pla.add_argument("--full", action="store_true",
                     help="print every chunk and every rank's figures (by default a plan "
                          f"past {LISTED_ROWS} chunks or {LISTED_RANKS} ranks is summarised: "
                          "min, median, max and the worst by name)")
    pla.add_argument("--plot", default=None, metavar="PNG",
                     help="draw the chunk grid over the point density, each chunk coloured by "
                          "its predicted cost and labelled with its rank")
