"""The default solve (one distributed screened Poisson problem) at scale: every process's memory,
the seams, weak scaling; the runs that benchmarks/fit_cost_model.py fits the memory model to.

    python benchmarks/solve_scale_benchmark.py city [--copies 50] [--columns 7] [--ranks 2]
        [--resolution 0.4] [--json PATH]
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
    python benchmarks/solve_scale_benchmark.py weak [--ks 1,2,4,8,16] [--resolution 0.2]
        K mirrored copies on K ranks (make_input(dir, K, 2, mirrored=True): two copies wide,
        K/2 long, no seams between copies; K:C, C copies wide; K:C:A, slabs along A, as in
        --ks 8:2:x,8:8,8:1:x,8:1), grid
        Kx2 (2xK where the slabs follow y), one thread each: the largest rank, client and
        server against K=1's, the client model's prediction, each step's peak of the largest
        client, and the largest slab's own points, padding and octree as its client logged
        them
    python benchmarks/solve_scale_benchmark.py example [--cases 0.2:1,0.2:5,0.2:auto,...]
        the example block at several cell sizes and slab counts: small clients for the fit
    python benchmarks/solve_scale_benchmark.py threads [--resolution 0.2]
        the example block with one thread per rank (1 and 2 ranks) against 2 threads per rank:
        the same bytes, or how far the surfaces are apart (the solver's thread noise)

Each mode writes its runs to benchmarks/results/solve_scale_MODE.json unless --json says
otherwise (each run dated: "measured"); the file replaces the mode's runs before (git keeps
the history), and fit_cost_model.py reads every such file.

A rank's peak is its own VmHWM (the report); a client's and the server's, their VmHWM sampled
every 0.25 s by the rank that runs them (poissonrecon/processes.py); the whole job's, the
largest sum of resident sets of mpirun's process tree seen at once (sampled every 0.5 s: a
lower bound). Runs take minutes to an hour on a 2-core machine; not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import json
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


def ingest_city(work: str, copies: int, columns: int, ranks: int,
                mirrored: bool = False, keep: float = 1.0) -> tuple[str, int]:
    paths, total = make_input(work, copies, columns, mirrored, keep)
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
    axis = "xy".index(solve.get("slab_axis", "x"))
    if axis == 1:  # slabs along y: the store's rows take the place of its columns
        counts = counts.T
    boundaries = solve.get("slab_boundaries", solve.get("slab_boundaries_x"))
    ncx = counts.shape[1]
    centres = meta.cell_origin[axis] + (np.arange(ncx) + 0.5) * meta.cell_size
    slab_of_column = np.searchsorted(boundaries, centres)
    slabs = solve["slabs"]
    points = np.bincount(slab_of_column, counts.sum(axis=0), minlength=slabs)
    cells = np.bincount(slab_of_column, np.count_nonzero(counts, axis=0), minlength=slabs)
    # the length (cells of the run) of the surface along each cut between two slabs: a slab's
    # padding grows with it (docs/performance.md, "Weak scaling of memory")
    columns = np.clip(np.searchsorted(meta.cell_origin[axis] + np.arange(1, ncx) * meta.cell_size,
                                      boundaries), 0, ncx - 1)
    cut = np.count_nonzero(counts[:, columns], axis=0) * meta.cell_size / cell
    sides = [(cut[i - 1] if i > 0 else 0.0) + (cut[i] if i < slabs - 1 else 0.0)
             for i in range(slabs)]
    return {"slab_points": [int(p) for p in points],
            "slab_surface_cells": [round(c * meta.cell_size ** 2 / cell ** 2) for c in cells],
            "slab_boundary_cells": [round(b) for b in sides]}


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
    """K copies of the example on K ranks, two copies wide or as ``--ks`` says (K:C, C wide;
    K:C:A, the slabs along A, --solver-axis), on a grid Kx2 or 2xK (each slab holds about the
    points of one of K=1's): each process kind's peak against K=1's, the client model's
    prediction beside it, the client's own peak in each step, and what the client of the
    largest slab logged of its own points, its padding's and its octree (phases.client_slabs)."""
    from mpirecon.poissonrecon.slabs import slab_axis
    from mpirecon.store.format import read_meta

    rows = []

    for case in args.ks.split(","):
        k, columns, axis = _weak_case(case)
        work = tempfile.mkdtemp(prefix=f"mpirecon-weak{k}-")
        try:
            store, total = ingest_city(work, k, columns, min(k, 2), mirrored=True)
            bbox = read_meta(store).bbox
            along = slab_axis(bbox, axis)
            # Kx2 chunks, K across the slabs (2xK where they follow y), so that each rank's
            # chunks lie side by side along the slabs, as at K=1
            grid = f"{k}x2" if along == 0 else f"2x{k}"
            row = run_case(store, work, f"weak-K{k}", k, grid, args.resolution,
                           extra=("--solver-axis", axis))
            row["points"], row["K"], row["columns"] = total, k, min(columns, k)
            kinds = {"client": "PoissonReconCli", "server": "PoissonReconSer",
                     "rank": "python"}
            for kind, name in kinds.items():
                row[f"largest_{kind}_mb"] = max((p for n, p in row["processes_mb"] if n == name),
                                                default=0)
            row["largest_process_mb"] = max(p for _, p in row["processes_mb"])
            report = json.load(open(os.path.join(work, f"weak-K{k}.json")))
            solve = report["resolved"]["distributed_solve"]
            row["slab_axis"] = solve["slab_axis"]
            if along != slab_axis(bbox):
                # a layout the plan never chooses, which the memory model does not cover
                row["held_out"] = ("slabs forced across the longer side (--solver-axis): the "
                                   "client model has no term for the cuts' length")
            row["client_slabs"] = solve["client_slabs"]
            # the largest client's own peak in each of its steps
            steps = solve["client_step_peak_bytes"]
            biggest = max(range(len(steps)), key=lambda r: max(steps[r].values(), default=0))
            row["largest_client_step_peaks_mb"] = {
                name: round(b / MB) for name, b in steps[biggest].items()}
            rows.append(row)
            print_row(row)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    first = rows[0]
    for row in rows:
        for kind in ("process", "rank", "client", "server"):
            row[f"{kind}_vs_K1"] = round(row[f"largest_{kind}_mb"]
                                         / first[f"largest_{kind}_mb"], 3)
    print_table(["K", "columns", "axis", "points", "slabs (p)", "wall_s", "rank_MB", "vs_K1",
                 "client_MB", "vs_K1", "model_MB", "server_MB", "vs_K1"],
                [[r["K"], r["columns"], r["slab_axis"], r["points"],
                  f"{r.get('slabs', '-')} ({r.get('partition_depth', '-')})", r["wall_s"],
                  r["largest_rank_mb"], r["rank_vs_K1"], r["largest_client_mb"],
                  r["client_vs_K1"], r.get("predicted_client_mb", "-"),
                  r["largest_server_mb"], r["server_vs_K1"]] for r in rows])
    steps = list(rows[0]["largest_client_step_peaks_mb"])
    print("\nthe largest client's own peak in each step (MB), per run (its log):")
    print_table(["K", "columns", "axis"] + [s.split(": ")[-1][:10] for s in steps],
                [[r["K"], r["columns"], r["slab_axis"]]
                 + [r["largest_client_step_peaks_mb"].get(s, "-") for s in steps] for r in rows])
    print("\nthe largest slab by octree nodes, per run (its client's log):")
    print_table(["K", "slab", "points", "padding", "nodes", "cut_cells"],
                [_largest_slab(r) for r in rows])
    return rows


def _weak_case(case: str) -> tuple[int, int, str]:
    """K[:C[:A]] of --ks: K copies, C wide (default 2), slabs along A (default auto)."""
    parts = case.split(":")
    return (int(parts[0]), int(parts[1]) if len(parts) > 1 else 2,
            parts[2] if len(parts) > 2 else "auto")


def _largest_slab(row: dict) -> list:
    """K, and the slab with the most octree nodes: its own points, its padding's points, its
    nodes, and the length of the surface along its cuts (slab_measures)."""
    slabs = [s for s in row["client_slabs"] if "nodes" in s]
    if not slabs:
        return [row["K"]] + ["-"] * 5
    big = max(slabs, key=lambda s: s["nodes"])
    cut = row.get("slab_boundary_cells", [])
    return [row["K"], big["slab"], big["points"], big["padding_points"], big["nodes"],
            cut[big["slab"]] if big["slab"] < len(cut) else "-"]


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
    w.add_argument("--ks", default="1,2,4,8,16")
    w.add_argument("--resolution", type=float, default=0.2)
    w.add_argument("--json", default=None)
    e = sub.add_parser("example")
    e.add_argument("--cases", default="0.2:1,0.2:5,0.2:auto,0.15:1,0.15:auto,0.3:1,0.4:40",
                   help="RESOLUTION:SLABS,... (SLABS a number or auto)")
    e.add_argument("--json", default=None)
    t = sub.add_parser("threads")
    t.add_argument("--resolution", type=float, default=0.2)
    t.add_argument("--json", default=None)
    args = p.parse_args(argv)
    runs = {"city": city, "size": city, "slabs": slab_counts, "weak": weak,
            "example": example, "threads": threads}[args.mode](args)
    today = datetime.date.today().isoformat()
    for run in runs:
        run.setdefault("measured", today)
    path = args.json or os.path.join(REPO, "benchmarks", "results",
                                     f"solve_scale_{args.mode}.json")
    with open(path, "w") as fh:
        json.dump({"mode": args.mode, "runs": runs}, fh, indent=1)


if __name__ == "__main__":
    main()
