"""The solve's memory model (mpirecon/planning/costmodel.py) against every run measured, and
fitted again: a tool of its own, apart from the benchmarks that measure the runs.

    python benchmarks/fit_cost_model.py [RESULT.json...] [--server SERVER.json...]
        [--json benchmarks/results/cost_model_fit.json]

RESULT.json: solve_scale_benchmark.py's runs (by default every `solve_scale_*.json` of
benchmarks/results); SERVER.json: server_memory_benchmark.py's servers (by default its
`server_memory_terrain.json` and `server_memory_strip.json`). For each process kind (the largest
client of a run, each rank's own process, the server) it prints the committed model's error on
every process measured, the constants a fit by the least worst relative error would give (the
criterion the models are held to: every process within 20%), and each process predicted by a fit
that leaves out its whole group of near-duplicates (the same run measured twice, or a 4x4 and a
1x1 grid whose slabs are the same: rows whose model inputs agree within 2%), so that a row is
never predicted from its own twin. The clients are fitted on the runs of today's solver patch
level alone (a client of another level holds other bytes a node); the ranks and the server on
every run. Runs marked `held_out` (measured to check a prediction, or in a layout the plan
never chooses: slabs forced across the longer side) are never fitted:
the committed model's error on them is printed apart. Then the projection to the seed's 1.18
billion points. Takes seconds; the data it reads takes hours to measure (solve_scale_benchmark.py,
server_memory_benchmark.py).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys

import numpy as np
from benchlib import REPO, print_table, write_json

sys.path.insert(0, REPO)

MB = 1e6
RESULTS = os.path.join(REPO, "benchmarks", "results")
NEAR_DUPLICATE = 0.02  # model inputs within 2% of each other: one group when leaving out


def largest_slab(r: dict) -> tuple[float, float, str]:
    """(points, surface cells) of a run's largest slab: measured from the server's slab
    boundaries where the run has them (slab_measures), else the mean times the model's
    imbalance; and which of the two it is."""
    from mpirecon.planning import costmodel

    if "slab_points" in r:
        return max(r["slab_points"]), max(r["slab_surface_cells"]), "measured"
    share = (costmodel.SLAB_IMBALANCE if r["slabs"] > 1 else 1.0) / r["slabs"]
    return r["points"] * share, r["surface_cells"] * share, "mean x imbalance"


# the solver patch levels whose clients hold the bytes of today's: level 9 changed the time of
# a constraint pass (it gathers only where the coefficients reach), not the tree or its fields
SAME_CLIENTS = {"8": ("8",), "9": ("8", "9")}


def fit(args) -> dict:
    """The client model: a least-squares fit on every run's largest slab as measured (a fixed
    part, bytes per point and per surface cell), each run's client against the plan's model
    (the slabs' mean times the imbalance), and the plan's form fitted (fit_client_model);
    then the ranks' and the server's models, and the projection."""
    from mpirecon.planning import costmodel
    from mpirecon.poissonrecon.programs import PATCH_LEVEL

    measured = load_runs(args.results)
    every = [r for r in measured if not r.get("held_out")]
    held_out = [r for r in measured if r.get("held_out")]
    # the clients of today's solver: a client of another patch level holds other bytes a node
    # (level 8's 32-bit node indices: about a fifth less), so only the ranks' model, which
    # the solver does not touch, and the server's take every run
    levels = SAME_CLIENTS[PATCH_LEVEL]
    runs = [r for r in every if str(r.get("solver_patch_level")) in levels]
    earlier = [r for r in every if str(r.get("solver_patch_level")) not in levels]
    if len(runs) < 5:
        sys.exit(f"{len(runs)} runs of solver patch levels {levels}, too few for the client's "
                 "fit: run solve_scale_benchmark.py example and weak first")
    slabs = [largest_slab(r) for r in runs]
    y = np.array([max(r["client_peaks_mb"]) * MB for r in runs])
    a = np.array([[1.0, p, c] for p, c, _ in slabs])
    (base, per_point, per_cell), *_ = np.linalg.lstsq(a, y, rcond=None)
    rows, worst = [], 0.0
    imbalance = [max(max(r["slab_points"]) * r["slabs"] / r["points"],
                     max(r["slab_surface_cells"]) * r["slabs"] / r["surface_cells"])
                 for r in runs if "slab_points" in r and r["slabs"] > 1]
    for r, (p, c, how), yi in zip(runs, slabs, y):
        model = costmodel.solve_client_peak(r["surface_cells"], r["points"], r["slabs"])
        fitted = base + per_point * p + per_cell * c
        # the server's model needs the octree's depth (recorded since 2026-12-20)
        server = (costmodel.solve_server_peak(r["surface_cells"], r["lattice_depth"],
                                              r["partition_depth"], r["slabs"], r["points"])
                  if "lattice_depth" in r else math.nan)
        error = model / yi - 1
        worst = max(worst, abs(error))
        rows.append([r["label"], r["points"], r["slabs"], r["partition_depth"], round(p),
                     round(c), how, round(yi / MB), round(model / MB), f"{error:+.0%}",
                     round(fitted / MB), r["server_peak_mb"],
                     f"{server / (r['server_peak_mb'] * MB):.2f}"])
    print_table(["run", "points", "slabs", "pdepth", "slab_points", "slab_cells", "largest",
                 "client_MB", "model_MB", "model_err", "fit_MB", "server_MB",
                 "model/server"], rows)
    print(f"least squares: client = {base / MB:.0f} MB + {per_point:.0f} B x points + "
          f"{per_cell:.0f} B x surface cells of its largest slab (the model: "
          f"{costmodel.CLIENT_BASE / MB:.0f} MB + {costmodel.CLIENT_PER_POINT:.0f} B + "
          f"{costmodel.CLIENT_PER_SURFACE_CELL:.0f} B, times the imbalance "
          f"{costmodel.SLAB_IMBALANCE} on the mean); worst client error of the model: "
          f"{worst:.0%}; measured imbalance (largest slab / mean, points or cells): "
          f"{max(imbalance, default=math.nan):.2f} at most")
    client = fit_client_model(runs)
    own = fit_rank_model(every)
    server = fit_server_model(every, args.server)
    result = {"fit_client_base_bytes": round(base), "fit_client_per_point_bytes": round(per_point),
              "fit_client_per_cell_bytes": round(per_cell),
              "worst_client_error": round(worst, 3), "client_model": client,
              "largest_measured_imbalance": round(max(imbalance, default=math.nan), 3),
              "rows": rows, "rank_model": own, "server_model": server,
              "held_out": check_held_out(held_out),
              "earlier_levels": check_earlier_clients(earlier, PATCH_LEVEL),
              "projection": project(every),
              # a server allowed more, for the partitions the clients' memory asks
              "projection_server_16gb": project(every, server_memory=16e9)}
    return result


def minimax(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """The coefficients c >= 0 of the model x @ c whose worst relative error on ``y`` is the
    least (the criterion the models are held to: every process within 20%), by linear
    programming; and that error. Each column is scaled to at most 1 for the solver (HiGHS
    treats coefficients below 1e-9 as zero)."""
    from scipy.optimize import linprog

    a = x / y[:, None]
    scale = np.abs(a).max(axis=0)
    scale[scale == 0] = 1.0
    a = a / scale
    n, m = a.shape[1], len(a)
    # minimise t with -t <= a c - 1 <= t
    bound = np.vstack([np.c_[a, -np.ones(m)], np.c_[-a, -np.ones(m)]])
    res = linprog(np.r_[np.zeros(n), 1.0], A_ub=bound, b_ub=np.r_[np.ones(m), -np.ones(m)],
                  bounds=[(0, None)] * (n + 1), method="highs")
    if res.status != 0:
        raise RuntimeError(f"minimax fit: {res.message}")
    return res.x[:n] / scale, float(res.x[n])


def near_duplicate_groups(x: np.ndarray, tolerance: float = NEAR_DUPLICATE) -> np.ndarray:
    """A group number per row: rows whose every model input agrees within ``tolerance``
    (relative) are one group, and so, transitively, are their own near-duplicates."""
    group = np.arange(len(x))

    def root(i):
        while group[i] != i:
            i = group[i]
        return i

    scale = np.maximum(np.abs(x), 1e-300)
    for i in range(len(x)):
        for j in range(i):
            close = np.abs(x[i] - x[j]) <= tolerance * np.maximum(scale[i], scale[j])
            if close.all():
                group[root(i)] = root(j)
    return np.array([root(i) for i in range(len(x))])


def left_out_errors(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each sample's relative error under the minimax fit to the others, its whole group of
    near-duplicates left out with it (near_duplicate_groups)."""
    groups = near_duplicate_groups(x)
    out = []
    for i in range(len(y)):
        others = groups != groups[i]
        out.append(x[i] @ minimax(x[others], y[others])[0] / y[i] - 1)
    return np.array(out)


def fit_client_model(runs) -> dict:
    """The client model in the plan's own form (costmodel.solve_client_peak: a fixed part and
    bytes per point and per surface cell of the mean slab times the imbalance, for the job's
    points and cells), fitted to the largest client of every run by the least worst error;
    each run against it and against a fit that leaves it out."""
    from mpirecon.planning import costmodel

    y = np.array([max(r["client_peaks_mb"]) * MB for r in runs])
    share = np.array([(costmodel.SLAB_IMBALANCE if r["slabs"] > 1 else 1.0) / r["slabs"]
                      for r in runs])
    x = np.column_stack([np.ones(len(runs)),
                         share * np.array([r["points"] for r in runs], float),
                         share * np.array([r["surface_cells"] for r in runs], float)])
    coef, worst = minimax(x, y)
    left = left_out_errors(x, y)
    rows = [[r["label"], r["slabs"], round(yi / MB), round(x[i] @ coef / MB),
             f"{x[i] @ coef / yi - 1:+.0%}", f"{left[i]:+.0%}"]
            for i, (r, yi) in enumerate(zip(runs, y))]
    print_table(["run", "slabs", "client_MB", "minimax_MB", "error", "left_out"], rows)
    print(f"least worst error, client ({len(y)} runs, the plan's form): {coef[0] / MB:.1f} MB "
          f"+ {coef[1]:.1f} B x points + {coef[2]:.1f} B x surface cells of the mean slab x "
          f"{costmodel.SLAB_IMBALANCE}; worst error {worst:.1%}, of a fit leaving each out "
          f"with its near-duplicates "
          f"{np.abs(left).max():.1%}")
    return {"fit": [round(coef[0]), round(coef[1], 1), round(coef[2], 1)], "rows": rows,
            "worst_error": round(worst, 3),
            "worst_left_out_error": round(float(np.abs(left).max()), 3)}


SLABS_FREE_SERVER = 3  # the patch level from which the server's memory is free of the slabs


def server_samples(runs, server_paths: list[str]) -> list[tuple]:
    """(label, partition depth, slabs, covered x-y cells of that depth, server bytes, whether
    its memory was free of the slabs) of every server measured: the runs' (whose
    covered cells the plan's estimate gives, from the octree's depth; a run without it takes
    it from a run of the same points and cell size, and one without either is left out), and
    the terrain of server_memory_benchmark.py. A server of an unrecorded patch level was
    measured before level 3."""
    from mpirecon.planning import costmodel

    def slabs_free(level):
        return level is not None and int(level) >= SLABS_FREE_SERVER

    depths = {(r["points"], r.get("resolution")): r["lattice_depth"]
              for r in runs if "lattice_depth" in r}
    out = []
    for r in runs:
        depth = r.get("lattice_depth", depths.get((r["points"], r.get("resolution"))))
        if depth is None or "server_peak_mb" not in r:
            continue
        out.append((f"{r['label']}-{r['slabs']}", r["partition_depth"], r["slabs"],
                    costmodel.partition_cells(r["surface_cells"], depth, r["partition_depth"]),
                    r["server_peak_mb"] * MB, slabs_free(r.get("solver_patch_level"))))
    for data in (json.load(open(path)) for path in server_paths):
        shape = "strip" if data.get("breadth_m", data["side_m"]) < data["side_m"] else "terrain"
        for row in data["rows"]:
            out.append((f"{shape}-{row['slabs']}", row["partition_depth"], row["slabs"],
                        row["covered_partition_cells"], row["server_peak_mb"] * MB,
                        slabs_free(data.get("patch_level"))))
    return out


def fit_server_model(runs, server_paths: list[str]) -> dict:
    """The server (costmodel.server_peak_of_cells): a fixed part, bytes per covered x-y cell
    of the partition depth and per such cell over the slabs (and, to show that it adds
    nothing, per cell of the 2^p x 2^p cross-section), fitted by the least worst relative
    error to every server measured whose memory does not grow with the slabs (patch level 3);
    each against the plan's model, and each predicted by a fit that leaves it out. The
    servers measured before (their load balance's table and coarse maps grew as slabs x 4^p)
    against the model, with what they held more per slab per cell of 4^p."""
    from mpirecon.planning import costmodel

    samples = server_samples(runs, server_paths)
    now = [s for s in samples if s[5]]
    if len(now) < 5:
        sys.exit(f"{len(now)} servers measured whose memory is free of the slabs (patch level "
                 "3), too few for the fit: run server_memory_benchmark.py first")
    x = np.array([[1.0, cells, cells / slabs, 4.0 ** depth]
                  for _, depth, slabs, cells, *_ in now])
    y = np.array([s[4] for s in now])
    coef, worst_fit = minimax(x, y)
    left = left_out_errors(x, y)
    rows, worst = [], 0.0
    for i, (label, depth, slabs, cells, measured, _) in enumerate(now):
        model = costmodel.server_peak_of_cells(cells, depth, slabs)
        worst = max(worst, abs(model / measured - 1))
        rows.append([label, depth, slabs, round(cells), round(measured / MB), round(model / MB),
                     f"{model / measured - 1:+.0%}", f"{left[i]:+.0%}"])
    print_table(["server", "pdepth", "slabs", "covered", "server_MB", "model_MB", "error",
                 "left_out"], rows)
    print(f"least worst error, server ({len(y)}): {coef[0] / MB:.1f} MB + {coef[1]:.0f} B x "
          f"covered cells of depth p + {coef[2]:.0f} B x those / slabs + {coef[3]:.2f} B x "
          f"4^p (worst {worst_fit:.1%}); worst error of the model {worst:.1%}, of a fit "
          f"leaving each out with its near-duplicates {np.abs(left).max():.1%}")
    earlier = []
    for label, depth, slabs, cells, measured, _ in (s for s in samples if not s[5]):
        model = costmodel.server_peak_of_cells(cells, depth, slabs)
        earlier.append([label, depth, slabs, round(cells), round(measured / MB),
                        round(model / MB), f"{measured / model - 1:+.0%}",
                        f"{(measured - model) / (slabs * 4.0 ** depth):+.1f}"])
    if earlier:
        print("servers measured before patch level 3 (the load balance's table and the "
              "coarse maps grew as slabs x 4^p), against the model:")
        print_table(["server", "pdepth", "slabs", "covered", "server_MB", "model_MB",
                     "held_more", "B/slab/4^p"], earlier)
    return {"fit": [round(coef[0]), round(coef[1], 1), round(coef[2], 1), round(coef[3], 2)],
            "rows": rows, "worst_error": round(worst, 3),
            "worst_left_out_error": round(float(np.abs(left).max()), 3),
            "earlier_rows": earlier}


def fit_rank_model(runs) -> dict:
    """A distributed rank's own process (planning/costmodel.distributed_own_peak): the
    largest of its read (its chunks' points, the largest chunk's read, merge and normals),
    its cut (one column of its chunks) and its finish (one chunk's surface back from disk,
    trimmed and clipped), each measured as the rank's high-water mark when the stage ended
    (a stage that did not raise it shows the one before: '<'); the model's error on every
    rank with chunks, and the stages' constants fitted (fit_rank_constants)."""
    from mpirecon.planning import costmodel

    rows, inputs = [], []
    for run_index, r in enumerate(runs):
        if "rank_stage_peaks_mb" not in r or "chunks" not in r:
            continue  # measured before the stages' peaks were reported
        for rank, peak in enumerate(r["rank_peaks_mb"]):
            figures = rank_figures(r, rank)
            if figures is None:
                continue
            points, largest, column, largest_cells = figures
            stages = r["rank_stage_peaks_mb"][rank]
            read = stages.get("read points, normals", 0)
            cut = stages.get("cut surfaces", read)
            finish = stages.get("trim and clip", cut)
            model = costmodel.distributed_own_peak(points, largest, column, largest_cells)
            inputs.append((run_index, (points, largest, column, largest_cells), peak * MB,
                           (read * MB, cut * MB, finish * MB)))
            rows.append([r["label"], rank, points, largest, column, largest_cells, read,
                         cut if cut > read else "<", finish if finish > cut else "<", peak,
                         round(model / MB), f"{model / (peak * MB) - 1:+.0%}"])
    print_table(["run", "rank", "points", "largest", "column_cells", "largest_cells", "read_MB",
                 "cut_MB", "finish_MB", "rank_MB", "model_MB", "err"], rows)
    out = {"rows": rows,
           "worst_rank_error": max((abs(float(row[-1].rstrip("%"))) / 100 for row in rows),
                                   default=math.nan)}
    print(f"worst rank error of the model: {out['worst_rank_error']:.0%}")
    out.update(fit_rank_constants(inputs, [r["label"] for r in runs], run_groups(runs)))
    return out


def fit_rank_constants(inputs, labels, groups) -> dict:
    """The constants of costmodel.distributed_own_peak, each stage by the least worst relative
    error (``inputs``: (run, the rank's figures, its peak and its stages' marks)): the read
    (a fixed part, bytes per point and per point of the largest chunk) on every rank's read
    mark; the cut (bytes per surface cell of the largest column and of the largest chunk)
    and the finish (per surface cell of the largest chunk) on a fixed part after the read,
    together, on the ranks where each set a new mark. Then the model's worst error over the
    ranks' peaks, and that of a fit that leaves out each run in turn with its near-duplicates
    (``groups``: a group per run; the same run measured again is one group)."""
    from mpirecon.planning import costmodel

    def stage_fit(keep):
        mine = [i for i in inputs if keep(i[0])]
        read_x = np.array([[1.0, f[0], f[1]] for _, f, _, _ in mine])
        read_y = np.array([marks[0] for *_, marks in mine])
        (read_base, per_point, per_largest), _ = minimax(read_x, read_y)
        rows, marks_y = [], []
        for _, (_, _, column, cells), _, (read, cut, finish) in mine:
            if cut > read:
                rows.append([1.0, column, cells, 0.0])
                marks_y.append(cut)
            if finish > cut:
                rows.append([1.0, 0.0, 0.0, cells])
                marks_y.append(finish)
        (after, per_column, per_chunk, per_cell), _ = minimax(np.array(rows), np.array(marks_y))
        return (read_base, per_point, per_largest, after, per_column, per_chunk, per_cell)

    def errors(constants, keep):
        return [costmodel.distributed_own_peak(*figures, constants=constants) / peak - 1
                for run, figures, peak, _ in inputs if keep(run)]

    constants = stage_fit(lambda run: True)
    error = max(map(abs, errors(constants, lambda run: True)))
    left = {}  # each run's worst rank under the fit to the runs of other groups
    for out_run in sorted({i[0] for i in inputs}):
        twins = {run for run in {i[0] for i in inputs} if groups[run] == groups[out_run]}
        others = stage_fit(lambda run, twins=twins: run not in twins)
        left[out_run] = max(map(abs, errors(others, lambda run, out_run=out_run:
                                            run == out_run)))
    names = ["read base", "per point", "per largest chunk's point", "after-read base",
             "cut: per column cell", "cut: per largest chunk's cell",
             "finish: per largest chunk's cell"]
    print(f"least worst error, rank ({len(inputs)} ranks, each stage on its marks): "
          + ", ".join(f"{n} {c / MB:.1f} MB" if "base" in n else f"{n} {c:.1f} B"
                      for n, c in zip(names, constants))
          + f"; worst error {error:.1%}, of a fit leaving each run out "
          f"{max(left.values()):.1%}, near-duplicates left out together ("
          + ", ".join(f"{labels[run]} {e:.0%}" for run, e in left.items()) + ")")
    return {"least_worst_fit": [round(c, 1) for c in constants],
            "least_worst_error": round(error, 3),
            "worst_left_out_run_error": round(max(left.values()), 3)}


def project(runs, server_memory=None) -> list[dict]:
    """1.18 billion points like the measured city (its surface cells per point, its solver
    seconds per surface cell and thread), at the default memory per slab, on 30 and on 300
    nodes of 16 ranks (one thread each): slabs, what each process holds, time. The server
    may take ``server_memory`` (--solver-server-memory; default costmodel.SERVER_MEMORY)."""
    from mpirecon.planning import costmodel

    server_memory = server_memory or costmodel.SERVER_MEMORY
    print(f"projection, the server allowed {server_memory / 1e9:.0f} GB:")

    # the largest city, measured with today's code where it was
    # (its slabs measured), the fastest of its runs: the machine's noise only ever slows one
    biggest = min(runs, key=lambda r: (-r["points"], "slab_points" not in r, r["wall_s"]))
    cells_per_point = biggest["surface_cells"] / biggest["points"]
    # solver CPU seconds per surface cell, from its slowest client's share
    solve_rate = biggest["seconds_solve"] * biggest["ranks"] / biggest["surface_cells"]
    points_rate = biggest["seconds_points"] * biggest["ranks"] / biggest["points"]
    other = (biggest["wall_s"] - biggest["seconds_solve"] - biggest["seconds_points"]) \
        * biggest["ranks"] / biggest["points"]
    out = []
    points = 1.18e9
    cells = cells_per_point * points
    from mpirecon.poissonrecon.slabs import (
        MAX_PARTITION_DEPTH,
        MAX_PARTITION_FILES,
        PARTITIONS_PER_SLAB,
    )

    # the octree's depth of a square city of that many surface cells, with a tenth to spare
    lattice_depth = math.ceil(math.log2(1.1 * math.sqrt(cells)))

    # the plan's slabs: enough for the memory, slabs of PARALLEL_SLAB_CELLS for many ranks;
    # the partition depth as slab_layout takes it (the data's x-extent taken as the cube's),
    # no deeper than the server may take
    def spanned(depth):  # the partitions the city spans (the cube is a tenth wider)
        return int(2 ** depth / 1.1)

    def depth_for(n):
        depth = min(MAX_PARTITION_DEPTH, math.ceil(math.log2(PARTITIONS_PER_SLAB * n)))
        while depth > 1 and costmodel.solve_server_peak(
                cells, lattice_depth, depth, min(n, spanned(depth)), points) > server_memory:
            depth -= 1
        return depth

    by_files = max(n for n in range(1, 4097) if n * 2 ** depth_for(n) <= MAX_PARTITION_FILES)
    slabs = max(costmodel.slabs_for_memory(cells, points),
                min(costmodel.slabs_for_parallelism(cells), by_files))
    depth = depth_for(slabs)
    # whole partitions: at most one slab each of those the data spans
    slabs = min(slabs, spanned(depth))
    server = costmodel.solve_server_peak(cells, lattice_depth, depth, slabs, points)
    for nodes in (30, 300):
        ranks = 16 * nodes
        busy = min(ranks, slabs)  # ranks past the slabs run no client
        client = costmodel.solve_client_peak(cells, points, slabs)
        seconds = (solve_rate * cells / busy + points_rate * points / ranks
                   + other * points / ranks)
        out.append({"nodes": nodes, "ranks": ranks, "points": points,
                    "surface_cells": round(cells), "slabs": slabs, "partition_depth": depth,
                    "slabs_per_client": math.ceil(slabs / ranks),
                    "partition_files": slabs * 2 ** depth,
                    "client_mb": round(client / MB), "server_mb": round(server / MB),
                    "lattice_depth": lattice_depth,
                    "rank_points": round(points / ranks),
                    "seconds": round(seconds)})
    print_table(["nodes", "ranks", "cells", "slabs", "pdepth", "per_client", "client_MB",
                 "server_MB", "seconds"],
                [[o["nodes"], o["ranks"], f"{o['surface_cells']:.3g}", o["slabs"],
                  o["partition_depth"], o["slabs_per_client"], o["client_mb"], o["server_mb"],
                  o["seconds"]] for o in out])
    return out



def rank_figures(r: dict, rank: int):
    """What the rank model takes of a rank of run ``r`` (costmodel.distributed_own_peak's
    arguments), or None for a rank without chunks."""
    mine = [c for c in r["chunks"] if c[1] == rank]
    if not mine:
        return None
    return (sum(c[3] for c in mine), max(c[3] for c in mine),
            r["rank_column_surface_cells"][rank], max(c[4] for c in mine))


def load_runs(paths: list[str]) -> list[dict]:
    """The distributed runs (those with slabs and their processes' peaks) of
    solve_scale_benchmark.py's result files (its `threads` mode keeps neither: it compares
    meshes and times)."""
    runs = []
    for path in paths:
        data = json.load(open(path))
        runs += [r for r in (data["runs"] if isinstance(data, dict) else data)
                 if "slabs" in r and "client_peaks_mb" in r]
    return runs


def run_groups(runs) -> list[int]:
    """A group per run for the rank fit: the same label, points and ranks is the same run
    measured again (on another day), so it is left out with its twin."""
    first: dict = {}
    return [first.setdefault((r["label"], r["points"], r.get("ranks")), i)
            for i, r in enumerate(runs)]


def check_earlier_clients(runs, level: str) -> list[list]:
    """The committed model on the largest client of each run of an earlier solver patch level
    (not in the client's fit): how much more those clients held."""
    from mpirecon.planning import costmodel

    rows = [[r["label"], r["points"], r["slabs"], r.get("solver_patch_level", "<3"),
             max(r["client_peaks_mb"]),
             round(costmodel.solve_client_peak(r["surface_cells"], r["points"], r["slabs"]) / MB)]
            for r in runs]
    for row in rows:
        row.append(f"{row[5] / row[4] - 1:+.0%}")
    if rows:
        print(f"clients of earlier solver patch levels (not fitted), against level {level}'s "
              "model:")
        print_table(["run", "points", "slabs", "patch_level", "client_MB", "model_MB", "error"],
                    rows)
    return rows


def check_held_out(runs) -> list[list]:
    """The committed model on the runs measured to check a prediction (never fitted): each
    process's measured peak (the largest client, the server, each rank's own process)
    against the model's."""
    from mpirecon.planning import costmodel

    rows = []
    for r in runs:
        figures = [("client", max(r["client_peaks_mb"]),
                    costmodel.solve_client_peak(r["surface_cells"], r["points"], r["slabs"])),
                   ("server", r["server_peak_mb"],
                    costmodel.solve_server_peak(r["surface_cells"], r["lattice_depth"],
                                                r["partition_depth"], r["slabs"], r["points"]))]
        for rank, peak in enumerate(r["rank_peaks_mb"]):
            mine = rank_figures(r, rank)
            if mine is not None:
                figures.append((f"rank {rank}", peak, costmodel.distributed_own_peak(*mine)))
        for process, measured, model in figures:
            rows.append([r["label"], r["points"], r["slabs"], r.get("solver_patch_level", "<3"),
                         process, measured, round(model / MB),
                         f"{model / (measured * MB) - 1:+.0%}"])
    if rows:
        print("held out of the fit (measured to check the model's prediction):")
        print_table(["run", "points", "slabs", "patch_level", "process", "measured_MB",
                     "model_MB", "error"], rows)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="*",
                   default=sorted(glob.glob(os.path.join(RESULTS, "solve_scale_*.json"))))
    p.add_argument("--server", nargs="+",
                   default=sorted(glob.glob(os.path.join(RESULTS, "server_memory_*.json"))),
                   help="server_memory_benchmark.py's results, for the server's fit")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    write_json(args.json, fit(args))


if __name__ == "__main__":
    main()
