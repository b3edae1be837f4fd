"""Solver benchmark: Open3D's one solve per chunk against one distributed solve, side by side.

For each grid, both solvers mesh the example block (or --store) at the same --resolution on the
same ranks, one after the other in this one run, alternating, so that their times are compared
on the same machine at the same moment. Prints wall seconds, the solve's share (the report's
distributed_solve seconds), the largest rank's peak memory, the largest solver process's (the
server and clients are processes of their own, not counted in the ranks') and the mesh's size;
writes JSON.

    python benchmarks/solver_benchmark.py [--store S.h5] [--grids 1x1,3x3] [--ranks 2]
        [--resolution 0.2] [--repeat 1] [--json benchmarks/results/solver.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchlib import example_store, print_table, run_mpirecon, write_json  # noqa: E402

SOLVERS = ("open3d", "distributed")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", default=None, help="point store (default: ingest the example)")
    p.add_argument("--grids", default="1x1,3x3")
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--resolution", type=float, default=0.2)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    work = tempfile.mkdtemp(prefix="mpirecon-solvers-")
    store = args.store or example_store(work)
    rows = []
    for k in range(args.repeat):
        for grid in args.grids.split(","):
            for solver in SOLVERS:
                out = os.path.join(work, f"{grid}-{solver}.ply")
                report = out.replace(".ply", ".json")
                t0 = time.perf_counter()
                run_mpirecon(args.ranks, "-q", "reconstruct", store, "-o", out, "--grid", grid,
                             "--resolution", args.resolution, "--threads", 1,
                             "--solver", solver, "--report", report, check=True)
                seconds = time.perf_counter() - t0
                rep = json.load(open(report))
                solve = rep["resolved"].get("distributed_solve", {})
                rows.append({"repeat": k, "grid": grid, "solver": solver, "ranks": args.ranks,
                             "seconds": round(seconds, 1),
                             "solve_seconds": solve.get("seconds_solve"),
                             "peak_rss_mb": round(max(r["peak_rss_bytes"]
                                                      for r in rep["ranks"]) / 2**20),
                             "solver_peak_rss_mb": round(solve["solver_peak_rss_bytes"] / 2**20)
                             if solve else None,
                             "triangles": rep["quality"]["triangles"]})
                os.remove(out)
    print(f"{args.ranks} ranks, one thread each, --resolution {args.resolution}")
    print_table(["grid", "solver", "seconds", "solve_s", "rank_peak_MB", "solver_peak_MB",
                 "triangles"],
                [[r["grid"], r["solver"], r["seconds"], r["solve_seconds"] or "-",
                  r["peak_rss_mb"], r["solver_peak_rss_mb"] or "-", r["triangles"]]
                 for r in rows])
    write_json(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
