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
    python benchmarks/solve_scale_benchmark.py weak [--ks 1,4,8] [--resolution 0.2]
        K copies on K ranks (make_input(dir, K, 2), grid Kx2, one thread each): the largest
        process against K=1's
    python benchmarks/solve_scale_benchmark.py threads [--resolution 0.2]
        the example block with one thread per rank (1 and 2 ranks) against 2 threads per rank:
        the same bytes, or how far the surfaces are apart (the solver's thread noise)
    python benchmarks/solve_scale_benchmark.py fit RESULT.json... [--json docs/...]
        the solve's memory model (planning/costmodel.py) fitted to every run measured, each
        process's prediction against its measure, and the projection to 1.18 billion points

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
    solve = report["resolved"].get("distributed_solve")
    if solve:
        predicted = report["resolved"]["predicted_solve"]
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
        # a rank and its client together (their peaks need not coincide: an upper bound)
        row["rank_with_client_mb"] = [r + c for r, c in zip(row["rank_peaks_mb"],
                                                            row["client_peaks_mb"])]
    return row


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
            print(json.dumps({k: v for k, v in row.items() if k != "mesh"}), flush=True)
        if args.mode == "city":
            ratio = rows[0]["open_edges_near_4x4_seams"] / max(
                rows[1]["open_edges_near_4x4_seams"], 1)
            rows[0]["near_seam_ratio_vs_1x1"] = round(ratio, 3)
        summary(rows)
        return rows
    finally:
        if not args.keep:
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
            print(json.dumps({k: v for k, v in row.items() if k != "mesh"}), flush=True)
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


def fit(args) -> dict:
    """The client model (a fixed part plus bytes per surface cell of a slab: the plan's cells
    over the slabs, the imbalance folded in) by least squares on every run, and each process's
    prediction against its measure."""
    from mpirecon.planning import costmodel

    runs = []
    for path in args.results:
        data = json.load(open(path))
        runs += [r for r in (data["runs"] if isinstance(data, dict) else data) if "slabs" in r]
    x = np.array([r["surface_cells"] / r["slabs"] for r in runs])
    parts = np.array([2.0 ** r["partition_depth"] for r in runs])
    y = np.array([max(r["client_peaks_mb"]) * MB for r in runs])
    a = np.column_stack([np.ones_like(x), x, parts])
    (base, per_cell, per_part), *_ = np.linalg.lstsq(a, y, rcond=None)
    rows, worst = [], 0.0
    for r, xi, pi, yi in zip(runs, x, parts, y):
        model = costmodel.solve_client_peak(r["surface_cells"], r["slabs"], r["partition_depth"])
        fitted = base + per_cell * xi + per_part * pi
        # the server's model needs the octree's depth (recorded since 2026-12-20; the depth
        # of older runs is not known here)
        server = (costmodel.solve_server_peak(r["surface_cells"], r["lattice_depth"],
                                              r["partition_depth"])
                  if "lattice_depth" in r else math.nan)
        errors = {"client": model / yi - 1, "server": server / (r["server_peak_mb"] * MB) - 1}
        worst = max(worst, abs(errors["client"]))
        rows.append([r["label"], r["points"], r["slabs"], r["partition_depth"], round(xi),
                     round(yi / MB), round(model / MB), round(fitted / MB),
                     f"{errors['client']:+.0%}", r["server_peak_mb"],
                     f"{errors['server']:+.0%}"])
    print_table(["run", "points", "slabs", "pdepth", "cells/slab", "client_MB", "model_MB",
                 "fit_MB", "client_err", "server_MB", "server_err"], rows)
    print(f"least squares: client = {base / MB:.0f} MB + {per_cell:.0f} B x cells per slab + "
          f"{per_part / MB:.3f} MB x partitions (the model: {costmodel.CLIENT_BASE / MB:.0f} MB "
          f"+ {costmodel.CLIENT_PER_SURFACE_CELL * costmodel.SLAB_IMBALANCE:.0f} B + "
          f"{costmodel.CLIENT_PER_PARTITION / MB:.3f} MB); worst client error of the model: "
          f"{worst:.0%}")
    own = fit_rank_model(runs)
    result = {"fit_client_base_bytes": round(base), "fit_client_per_cell_bytes": round(per_cell),
              "fit_client_per_partition_bytes": round(per_part),
              "worst_client_error": round(worst, 3), "rows": rows, "rank_model": own,
              "projection": project(runs)}
    return result


def fit_rank_model(runs) -> dict:
    """A distributed rank's own process (planning/costmodel.distributed_chunk_peaks, in the
    summed form it was fitted in, before the cut went a column at a time: today's model takes
    the larger of the read and one column's cut): its chunks' points held, the largest
    chunk's normals, its cut surfaces' cells; the model's
    error on every rank with chunks, and a least-squares fit of the three terms."""
    from mpirecon.planning import costmodel

    x, y, rows = [], [], []
    for r in runs:
        for rank, peak in enumerate(r["rank_peaks_mb"]):
            points = r["rank_chunk_points"][rank]
            if not points:
                continue
            terms = [points, r["rank_largest_chunk_points"][rank],
                     r["rank_chunk_surface_cells"][rank]]
            model = costmodel.DIST_RSS_BASE + costmodel.DIST_BYTES_PER_POINT * terms[0] \
                + costmodel.DIST_NORMALS_BYTES_PER_POINT * terms[1] \
                + costmodel.DIST_BYTES_PER_SURFACE_CELL * terms[2]
            x.append(terms)
            y.append(peak * MB - costmodel.DIST_RSS_BASE)
            rows.append([r["label"], rank, *terms, peak, round(model / MB),
                         f"{model / (peak * MB) - 1:+.0%}"])
    print_table(["run", "rank", "points", "largest", "cells", "rank_MB", "model_MB", "err"],
                rows)
    coef = np.linalg.lstsq(np.array(x, float), np.array(y), rcond=None)[0] if x else []
    if len(coef):
        print("least squares: rank = DIST_RSS_BASE + %.0f B x points + %.0f B x largest chunk's "
              "points + %.0f B x cells" % tuple(coef))
    return {"rows": rows, "fit_bytes": [round(c, 1) for c in coef]}


def project(runs) -> list[dict]:
    """1.18 billion points like the measured city (its surface cells per point, its solver
    seconds per surface cell and thread), at the default memory per slab, on 30 and on 300
    nodes of 16 ranks (one thread each): slabs, what each process holds, time."""
    from mpirecon.planning import costmodel

    biggest = max(runs, key=lambda r: r["points"])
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
    def depth_for(n):
        depth = min(MAX_PARTITION_DEPTH, math.ceil(math.log2(PARTITIONS_PER_SLAB * n)))
        while depth > 1 and costmodel.solve_server_peak(cells, lattice_depth, depth) \
                > costmodel.SERVER_MEMORY:
            depth -= 1
        return depth

    by_files = max(n for n in range(1, 4097) if n * 2 ** depth_for(n) <= MAX_PARTITION_FILES)
    slabs = max(costmodel.slabs_for_memory(cells),
                min(costmodel.slabs_for_parallelism(cells), by_files))
    depth = depth_for(slabs)
    # whole partitions: at most one slab each of those the data spans (the cube is about a
    # tenth wider than the city)
    slabs = min(slabs, int(2 ** depth / 1.1))
    server = costmodel.solve_server_peak(cells, lattice_depth, depth)
    for nodes in (30, 300):
        ranks = 16 * nodes
        busy = min(ranks, slabs)  # ranks past the slabs run no client
        client = costmodel.solve_client_peak(cells, slabs, depth)
        seconds = (solve_rate * cells / busy + points_rate * points / ranks
                   + other * points / ranks)
        out.append({"nodes": nodes, "ranks": ranks, "points": points,
                    "surface_cells": round(cells), "slabs": slabs, "partition_depth": depth,
                    "slabs_per_client": math.ceil(slabs / ranks),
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
    w = sub.add_parser("weak")
    w.add_argument("--ks", default="1,4,8")
    w.add_argument("--resolution", type=float, default=0.2)
    w.add_argument("--json", default=None)
    t = sub.add_parser("threads")
    t.add_argument("--resolution", type=float, default=0.2)
    t.add_argument("--json", default=None)
    f = sub.add_parser("fit")
    f.add_argument("results", nargs="+")
    f.add_argument("--json", default=None)
    args = p.parse_args(argv)
    result = {"city": city, "size": city, "weak": weak, "threads": threads,
              "fit": fit}[args.mode](args)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump({"mode": args.mode, "runs": result} if isinstance(result, list)
                      else result, fh, indent=1)


if __name__ == "__main__":
    main()
