"""The default solve (one distributed screened Poisson problem) at scale: every process's memory,
the seams, weak scaling, the memory model and a projection to the seed's 1.18 billion points.

    python benchmarks/solve_scale_benchmark.py city [--copies 50] [--columns 7] [--ranks 2]
        [--resolution 0.4] [--json docs/solve_scale_city.json]
        the synthetic city (jittered copies of the example block, ingest_benchmark.make_input)
        with the default solver on a 4x4 and a 1x1 grid and with --solver open3d on the 4x4,
        one after the other: wall time, each rank's peak, each of its client's, the server's,
        the whole job's; open edges near the 4x4 grid's seam lines in both default meshes
    python benchmarks/solve_scale_benchmark.py size [--copies 125] [--grid 6x6] [...]
        one default run of a larger city: the same figures
    python benchmarks/solve_scale_benchmark.py slabs [--counts 24,32] [--repeats 1] [...]
        the city's default on its 4x4 grid with each given number of slabs (--solver-slabs),
        alternating: what the slabs cost in time (their padding) against what they save in
        each client's memory
    python benchmarks/solve_scale_benchmark.py weak [--ks 1,4,8] [--resolution 0.2]
        K copies on K ranks (make_input(dir, K, 2), grid Kx2, one thread each): the largest
        process against K=1's
    python benchmarks/solve_scale_benchmark.py example [--cases 0.2:1,0.2:5,0.2:auto,...]
        the example block at several cell sizes and slab counts: small clients for the fit
    python benchmarks/solve_scale_benchmark.py threads [--resolution 0.2]
        the example block with one thread per rank (1 and 2 ranks) against 2 threads per rank:
        the same bytes, or how far the surfaces are apart (the solver's thread noise)
    python benchmarks/solve_scale_benchmark.py fit RESULT.json... [--server SERVER.json...]
            [--json docs/...]
        the solve's memory model (planning/costmodel.py) fitted to every run measured, by the
        least worst relative error (the models are held to every process within 20%): each
        run's largest client (in the plan's form: the mean slab times the imbalance), each
        rank's stages (the report's timeline), the server (with server_memory_benchmark.py's
        terrain, docs/server_memory*.json by default); each process's prediction against its
        measure and against a fit that leaves it out, and the projection to 1.18 billion
        points

A rank's peak is its own VmHWM (the report); a client's and the server's, their VmHWM sampled
every 0.25 s by the rank that runs them (poissonrecon/processes.py); the whole job's, the
largest sum of resident sets of mpirun's process tree seen at once (sampled every 0.5 s: a
lower bound). Runs take minutes to an hour on a 2-core machine; not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time

import numpy as np
from benchlib import REPO, print_table, run_measured, run_mpirecon
from ingest_benchmark import make_input

sys.path.insert(0, REPO)

MB = 1e6


def ingest_city(work: str, copies: int, columns: int, ranks: int) -> tuple[str, int]:
    paths, total = make_input(work, copies, columns)
    store = os.path.join(work, "city.h5")
    proc = run_mpirecon(ranks, "ingest", *paths, "-o", store, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(proc.stderr[-3000:])
    for path in paths:  # the store holds them now
        os.remove(path)
    return store, total


def run_case(store: str, work: str, label: str, ranks: int, grid: str, resolution: float,
             solver: str = "auto", extra=()) -> dict:
    """One reconstruction, measured: its figures, and the mesh's path."""
    mesh = os.path.join(work, f"{label}.ply")
    report_path = os.path.join(work, f"{label}.json")
    proc, wall, memory = run_measured(ranks, "reconstruct", store, "-o", mesh, "--grid", grid,
                                      "--resolution", resolution, "--threads", 1, "--solver",
                                      solver, "--report", report_path, "-q", *extra)
    if proc.returncode != 0:
        sys.exit(f"{label}: {proc.stderr[-3000:]}")
    report = json.load(open(report_path))
    row = {"label": label, "ranks": ranks, "grid": grid, "solver": solver,
           "resolution": resolution, "points": report["totals"].get("points"),
           "wall_s": round(wall, 1), "triangles": report["totals"]["triangles"],
           "rank_peaks_mb": [round(r["peak_rss_bytes"] / MB) for r in report["ranks"]],
           "job_peak_mb": round(memory["job_peak_bytes"] / MB),
           "processes_mb": [(p["name"], round(p["peak_bytes"] / MB))
                            for p in memory["processes"][:2 * ranks + 2]],
           "predicted_rank_peaks_mb": [round(p / MB) for p in
                                       report["resolved"].get("predicted_rank_peaks", [])],
           "mesh": mesh}
    # what each rank's chunks hold, as the plan counts them (for fitting a rank's model)
    predicted = report["resolved"].get("predicted", {})
    for key in ("points", "surface_cells"):
        row[f"rank_chunk_{key}"] = [
            sum(predicted[str(c["id"])][key] for c in report["chunks"] if c["rank"] == rank)
            for rank in range(ranks)]
    row["rank_largest_chunk_points"] = [
        max([predicted[str(c["id"])]["points"] for c in report["chunks"] if c["rank"] == rank],
            default=0) for rank in range(ranks)]
    # every chunk as the plan counts it: id, rank, column, points, surface cells
    row["chunks"] = [[c["id"], c["rank"], c["ix"], predicted[str(c["id"])]["points"],
                      round(predicted[str(c["id"])]["surface_cells"])] for c in report["chunks"]]
    # the cut goes a column of a rank's chunks at a time: the largest column's cells
    column_cells: dict[tuple[int, int], float] = {}
    for c in report["chunks"]:
        key = (c["rank"], c["ix"])
        column_cells[key] = column_cells.get(key, 0.0) + predicted[str(c["id"])]["surface_cells"]
    row["rank_column_surface_cells"] = [
        round(max([v for (rank, _), v in column_cells.items() if rank == r], default=0))
        for r in range(ranks)]
    # each rank's high-water mark as each of its stages ended (parallel/timeline.py)
    row["rank_stage_peaks_mb"] = [
        {t["stage"]: round(t["peak_rss_bytes"] / MB) for t in report["timeline"]
         if t["rank"] == r and "peak_rss_bytes" in t} for r in range(ranks)]
    solve = report["resolved"].get("distributed_solve")
    if solve:
        from mpirecon.poissonrecon.programs import find_programs, patch_level

        predicted = report["resolved"]["predicted_solve"]
        # the server's memory depends on it (fit_server_model)
        row["solver_patch_level"] = patch_level(os.path.dirname(find_programs()[0]))
        row.update(
            slabs=solve["slabs"], partition_depth=solve["partition_depth"],
            lattice_depth=solve["depth"],
            partition_files=solve["partition_files"], seconds_solve=solve["seconds_solve"],
            seconds_points=solve["seconds_points"], slabs_per_rank=solve["slabs_per_rank"],
            client_peaks_mb=[round(p / MB) for p in solve["client_peak_rss_bytes"]],
            server_peak_mb=round(solve["server_peak_rss_bytes"] / MB),
            surface_cells=predicted["surface_cells"],
            predicted_client_mb=round(predicted["client_peak_bytes"] / MB),
            predicted_server_mb=round(predicted["server_peak_bytes"] / MB),
            slabs_read_per_rank=[len(r) for r in solve["slabs_read_per_rank"]])
        row.update(slab_measures(store, solve, row["resolution"]))
        # a rank and its client together (their peaks need not coincide: an upper bound)
        row["rank_with_client_mb"] = [r + c for r, c in zip(row["rank_peaks_mb"],
                                                            row["client_peaks_mb"])]
    return row


def print_row(row: dict) -> None:
    """A run's figures as they come, one JSON line (the mesh's path left out)."""
    print(json.dumps({k: v for k, v in row.items() if k != "mesh"}), flush=True)


def slab_measures(store: str, solve: dict, cell: float) -> dict:
    """Each slab's points and surface cells, as the plan counts them (the store's cells with
    points, a column of store cells going to the slab that holds its centre), from the slab
    boundaries the server chose: what the client of the largest slab held (for fitting the
    client's model)."""
    from mpirecon.store.format import read_cell_offsets, read_meta

    meta = read_meta(store)
    ncx, ncy = meta.cell_shape
    counts = np.diff(read_cell_offsets(meta)).reshape(ncy, ncx)
    centres = meta.cell_origin[0] + (np.arange(ncx) + 0.5) * meta.cell_size
    slab_of_column = np.searchsorted(solve["slab_boundaries_x"], centres)
    slabs = solve["slabs"]
    points = np.bincount(slab_of_column, counts.sum(axis=0), minlength=slabs)
    cells = np.bincount(slab_of_column, np.count_nonzero(counts, axis=0), minlength=slabs)
    return {"slab_points": [int(p) for p in points],
            "slab_surface_cells": [round(c * meta.cell_size ** 2 / cell ** 2) for c in cells]}


def near_seams(mesh_path: str, store: str, nx: int, ny: int) -> dict:
    from mpirecon.merge.quality import seam_figures, seam_lines
    from mpirecon.output.read import read_mesh
    from mpirecon.store.format import read_meta

    meta = read_meta(store)
    return seam_figures(read_mesh(mesh_path), seam_lines(meta.bbox_xy, nx, ny))


def city(args) -> list[dict]:
    work = args.keep or tempfile.mkdtemp(prefix="mpirecon-city-")
    os.makedirs(work, exist_ok=True)
    try:
        t0 = time.perf_counter()
        store, total = ingest_city(work, args.copies, args.columns, args.ranks)
        print(f"{total:,} points ingested in {time.perf_counter() - t0:.0f} s", flush=True)
        rows = []
        cases = [(f"default-{args.grid}", args.grid, "auto")]
        if args.mode == "city":
            cases += [("default-1x1", "1x1", "auto"), ("open3d-4x4", "4x4", "open3d")]
        for label, grid, solver in cases:
            row = run_case(store, work, label, args.ranks, grid, args.resolution, solver)
            row["points"] = total
            if args.mode == "city" and solver == "auto":
                fig = near_seams(row["mesh"], store, 4, 4)
                row["open_edges_near_4x4_seams"] = fig["boundary_edges_near_seams"]
            rows.append(row)
            print_row(row)
        if args.mode == "city":
            ratio = rows[0]["open_edges_near_4x4_seams"] / max(
                rows[1]["open_edges_near_4x4_seams"], 1)
            rows[0]["near_seam_ratio_vs_1x1"] = round(ratio, 3)
        summary(rows)
        return rows
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


def slab_counts(args) -> list[dict]:
    """The city's default solve with each of --counts slabs, alternating, --repeats rounds:
    every run's figures (the solve's seconds beside each client's peak)."""
    work = tempfile.mkdtemp(prefix="mpirecon-slabs-")
    try:
        store, total = ingest_city(work, args.copies, args.columns, args.ranks)
        counts = args.counts.split(",")
        rows = []
        for repeat in range(args.repeats):
            for count in counts if repeat % 2 == 0 else reversed(counts):
                row = run_case(store, work, f"slabs-{count}-{repeat + 1}", args.ranks,
                               args.grid, args.resolution, extra=("--solver-slabs", count))
                row["points"], row["repeat"] = total, repeat
                rows.append(row)
                print_row(row)
        summary(rows)
        return rows
    finally:
        shutil.rmtree(work, ignore_errors=True)


def weak(args) -> list[dict]:
    rows = []
    for k in map(int, args.ks.split(",")):
        work = tempfile.mkdtemp(prefix=f"mpirecon-weak{k}-")
        try:
            store, total = ingest_city(work, k, 2, min(k, 2))
            row = run_case(store, work, f"weak-K{k}", k, f"{k}x2", args.resolution)
            row["points"], row["K"] = total, k
            row["largest_process_mb"] = max(p for _, p in row["processes_mb"])
            rows.append(row)
            print_row(row)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    first = rows[0]["largest_process_mb"]
    for row in rows:
        row["largest_vs_K1"] = round(row["largest_process_mb"] / first, 3)
    print_table(["K", "points", "slabs", "wall_s", "largest_MB", "vs_K1", "job_MB"],
                [[r["K"], r["points"], r.get("slabs", "-"), r["wall_s"],
                  r["largest_process_mb"], r["largest_vs_K1"], r["job_peak_mb"]]
                 for r in rows])
    return rows


def example(args) -> list[dict]:
    """The example block's default solve at several cell sizes and slab counts (2 ranks, 2x2,
    one thread each): small clients for the client model's fit, beside the cities."""
    from benchlib import example_store

    work = tempfile.mkdtemp(prefix="mpirecon-example-")
    try:
        store = example_store(work)
        rows = []
        for case in args.cases.split(","):
            resolution, slabs = case.split(":")
            extra = () if slabs == "auto" else ("--solver-slabs", slabs)
            row = run_case(store, work, f"example-{resolution}-{slabs}", 2, "2x2",
                           float(resolution), extra=extra)
            rows.append(row)
            print_row(row)
        summary(rows)
        return rows
    finally:
        shutil.rmtree(work, ignore_errors=True)


def threads(args) -> list[dict]:
    """The example block's default solve with one thread per rank (1 and 2 ranks: the same
    bytes) against more threads (1 rank x 2, 2 ranks x 2, each twice): how far the surfaces
    are apart (the solver's thread noise), and each client's busy threads."""
    from benchlib import example_store

    from mpirecon.geometry.distance import mesh_to_mesh
    from mpirecon.output.read import read_mesh

    work = tempfile.mkdtemp(prefix="mpirecon-threads-")
    try:
        store = example_store(work)
        cases = [(1, 1, "a"), (2, 1, "a"), (1, 2, "a"), (1, 2, "b"), (2, 2, "a"), (2, 2, "b")]
        rows, reference = [], None
        for ranks, per_rank, tag in cases:
            label = f"r{ranks}-t{per_rank}-{tag}"
            mesh = os.path.join(work, f"{label}.ply")
            report_path = os.path.join(work, f"{label}.json")
            proc, wall, _ = run_measured(ranks, "reconstruct", store, "-o", mesh, "--grid",
                                         "2x2", "--resolution", args.resolution, "--threads",
                                         per_rank, "--report", report_path, "-q")
            if proc.returncode != 0:
                sys.exit(proc.stderr[-3000:])
            solve = json.load(open(report_path))["resolved"]["distributed_solve"]
            data = open(mesh, "rb").read()
            m = read_mesh(mesh)
            row = {"run": label, "ranks": ranks, "threads": per_rank, "wall_s": round(wall, 1),
                   "seconds_solve": solve["seconds_solve"], "slabs": solve["slabs"],
                   "client_threads": solve["client_threads"], "triangles": m.n_triangles}
            if reference is None:
                reference = (data, m)
            else:
                d = np.concatenate([mesh_to_mesh(m, reference[1]),
                                    mesh_to_mesh(reference[1], m)]) / args.resolution
                row.update(same_bytes=data == reference[0],
                           distance_mean_cells=round(float(d.mean()), 5),
                           distance_p99_cells=round(float(np.quantile(d, 0.99)), 4),
                           distance_max_cells=round(float(d.max()), 3),
                           triangles_vs_reference=m.n_triangles - reference[1].n_triangles)
            rows.append(row)
            print(json.dumps(row), flush=True)
        print_table(["run", "slabs", "threads", "solve_s", "same", "mean_cells", "p99_cells",
                     "max_cells", "d_triangles"],
                    [[r["run"], r["slabs"], "/".join(map(str, r["client_threads"])),
                      r["seconds_solve"], r.get("same_bytes", "ref"),
                      r.get("distance_mean_cells", "-"), r.get("distance_p99_cells", "-"),
                      r.get("distance_max_cells", "-"), r.get("triangles_vs_reference", "-")]
                     for r in rows])
        return rows
    finally:
        shutil.rmtree(work, ignore_errors=True)


def summary(rows) -> None:
    print_table(["run", "points", "wall_s", "solve_s", "slabs", "rank_MB", "client_MB",
                 "server_MB", "job_MB", "near_seam"],
                [[r["label"], r["points"], r["wall_s"], r.get("seconds_solve", "-"),
                  r.get("slabs", "-"), max(r["rank_peaks_mb"]),
                  max(r.get("client_peaks_mb", [0])) or "-", r.get("server_peak_mb", "-"),
                  r["job_peak_mb"], r.get("open_edges_near_4x4_seams", "-")] for r in rows])


def largest_slab(r: dict) -> tuple[float, float, str]:
    """(points, surface cells) of a run's largest slab: measured from the server's slab
    boundaries where the run has them (slab_measures), else the mean times the model's
    imbalance; and which of the two it is."""
    from mpirecon.planning import costmodel

    if "slab_points" in r:
        return max(r["slab_points"]), max(r["slab_surface_cells"]), "measured"
    share = (costmodel.SLAB_IMBALANCE if r["slabs"] > 1 else 1.0) / r["slabs"]
    return r["points"] * share, r["surface_cells"] * share, "mean x imbalance"


def fit(args) -> dict:
    """The client model: a least-squares fit on every run's largest slab as measured (a fixed
    part, bytes per point and per surface cell), each run's client against the plan's model
    (the slabs' mean times the imbalance), and the plan's form fitted (fit_client_model);
    then the ranks' and the server's models, and the projection."""
    from mpirecon.planning import costmodel

    runs = []
    for path in args.results:
        data = json.load(open(path))
        runs += [r for r in (data["runs"] if isinstance(data, dict) else data) if "slabs" in r]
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
                                              r["partition_depth"], r["slabs"])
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
    own = fit_rank_model(runs)
    server = fit_server_model(runs, args.server)
    result = {"fit_client_base_bytes": round(base), "fit_client_per_point_bytes": round(per_point),
              "fit_client_per_cell_bytes": round(per_cell),
              "worst_client_error": round(worst, 3), "client_model": client,
              "largest_measured_imbalance": round(max(imbalance, default=math.nan), 3),
              "rows": rows, "rank_model": own, "server_model": server,
              "projection": project(runs),
              # a server allowed more, for the partitions the clients' memory asks
              "projection_server_16gb": project(runs, server_memory=16e9)}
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


def left_out_errors(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each sample's relative error under the minimax fit to all the others."""
    out = []
    for i in range(len(y)):
        others = np.arange(len(y)) != i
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
    for path in server_paths:
        data = json.load(open(path))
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
          f"leaving each out {np.abs(left).max():.1%}")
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
            mine = [c for c in r["chunks"] if c[1] == rank]
            if not mine:
                continue
            points = sum(c[3] for c in mine)
            largest = max(c[3] for c in mine)
            column = r["rank_column_surface_cells"][rank]
            largest_cells = max(c[4] for c in mine)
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
    out.update(fit_rank_constants(inputs, [r["label"] for r in runs]))
    return out


def fit_rank_constants(inputs, labels) -> dict:
    """The constants of costmodel.distributed_own_peak, each stage by the least worst relative
    error (``inputs``: (run, the rank's figures, its peak and its stages' marks)): the read
    (a fixed part, bytes per point and per point of the largest chunk) on every rank's read
    mark; the cut (bytes per surface cell of the largest column and of the largest chunk)
    and the finish (per surface cell of the largest chunk) on a fixed part after the read,
    together, on the ranks where each set a new mark. Then the model's worst error over the
    ranks' peaks, and that of a fit that leaves out each run in turn."""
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
    left = {}  # each run's worst rank under the fit to the other runs
    for out_run in sorted({i[0] for i in inputs}):
        others = stage_fit(lambda run, out_run=out_run: run != out_run)
        left[out_run] = max(map(abs, errors(others, lambda run, out_run=out_run:
                                            run == out_run)))
    names = ["read base", "per point", "per largest chunk's point", "after-read base",
             "cut: per column cell", "cut: per largest chunk's cell",
             "finish: per largest chunk's cell"]
    print(f"least worst error, rank ({len(inputs)} ranks, each stage on its marks): "
          + ", ".join(f"{n} {c / MB:.1f} MB" if "base" in n else f"{n} {c:.1f} B"
                      for n, c in zip(names, constants))
          + f"; worst error {error:.1%}, of a fit leaving each run out "
          f"{max(left.values()):.1%} (" + ", ".join(f"{labels[run]} {e:.0%}"
                                                   for run, e in left.items()) + ")")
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

    # the largest city, measured with today's code where it was (its slabs measured)
    biggest = max(runs, key=lambda r: (r["points"], "slab_points" in r))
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
                cells, lattice_depth, depth, min(n, spanned(depth))) > server_memory:
            depth -= 1
        return depth

    by_files = max(n for n in range(1, 4097) if n * 2 ** depth_for(n) <= MAX_PARTITION_FILES)
    slabs = max(costmodel.slabs_for_memory(cells, points),
                min(costmodel.slabs_for_parallelism(cells), by_files))
    depth = depth_for(slabs)
    # whole partitions: at most one slab each of those the data spans
    slabs = min(slabs, spanned(depth))
    server = costmodel.solve_server_peak(cells, lattice_depth, depth, slabs)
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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode", required=True)
    for name in ("city", "size"):
        s = sub.add_parser(name)
        s.add_argument("--copies", type=int, default=50 if name == "city" else 125)
        s.add_argument("--columns", type=int, default=7 if name == "city" else 11)
        s.add_argument("--ranks", type=int, default=2)
        s.add_argument("--resolution", type=float, default=0.4)
        s.add_argument("--grid", default="4x4" if name == "city" else "6x6")
        s.add_argument("--keep", default=None)
        s.add_argument("--json", default=None)
    sl = sub.add_parser("slabs")
    sl.add_argument("--counts", default="24,32")
    sl.add_argument("--repeats", type=int, default=1)
    sl.add_argument("--copies", type=int, default=50)
    sl.add_argument("--columns", type=int, default=7)
    sl.add_argument("--ranks", type=int, default=2)
    sl.add_argument("--resolution", type=float, default=0.4)
    sl.add_argument("--grid", default="4x4")
    sl.add_argument("--json", default=None)
    w = sub.add_parser("weak")
    w.add_argument("--ks", default="1,4,8")
    w.add_argument("--resolution", type=float, default=0.2)
    w.add_argument("--json", default=None)
    e = sub.add_parser("example")
    e.add_argument("--cases", default="0.2:1,0.2:5,0.2:auto,0.15:1,0.15:auto,0.3:1,0.4:40",
                   help="RESOLUTION:SLABS,... (SLABS a number or auto)")
    e.add_argument("--json", default=None)
    t = sub.add_parser("threads")
    t.add_argument("--resolution", type=float, default=0.2)
    t.add_argument("--json", default=None)
    f = sub.add_parser("fit")
    f.add_argument("results", nargs="+")
    f.add_argument("--server", nargs="+",
                   default=[os.path.join(REPO, "docs", name) for name in (
                       "server_memory_2026-12-23.json", "server_memory_2026-12-23_strip.json",
                       "server_memory.json", "server_memory_2026-12-21.json")],
                   help="server_memory_benchmark.py's results, for the server's fit")
    f.add_argument("--json", default=None)
    args = p.parse_args(argv)
    result = {"city": city, "size": city, "slabs": slab_counts, "weak": weak,
              "example": example, "threads": threads, "fit": fit}[args.mode](args)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump({"mode": args.mode, "runs": result} if isinstance(result, list)
                      else result, fh, indent=1)


if __name__ == "__main__":
    main()
