"""Scaling benchmark: one 4x4 reconstruction of the example on 1, 2 and (oversubscribed, for
memory) 4 ranks with 1 thread each, against one process meshing the whole cloud at the same
finest cell with all cores as threads (the seed's "one node without chunking").

Prints wall time, speedup, total CPU seconds (sum over ranks of their busy time is not CPU
time: this uses the children's rusage) and peak RSS per rank; writes JSON. Run side by side in
one invocation; not part of the test suite.

    python benchmarks/scaling_benchmark.py [--store S.h5] [--grid 4x4] [--resolution 0.15]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time

from benchlib import REPO, example_store, run_mpirecon


def run(store, work, ranks, grid, resolution, threads, workdir=False):
    out = os.path.join(work, f"mesh-{ranks}-{grid}-{threads}-{int(workdir)}.ply")
    report_path = out.replace(".ply", ".json")
    extra = ["--workdir", out.replace(".ply", ".work")] if workdir else []
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    run_mpirecon(ranks, "-q", "reconstruct", store, "-o", out, "--grid", grid, "--resolution",
                 resolution, "--threads", threads, "--report", report_path,
                 # the chunk-by-chunk solve (docs/performance.md); the distributed one's time
                 # and memory against it: benchmarks/solver_benchmark.py
                 "--solver", "open3d", *extra, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    report = json.load(open(report_path))
    return {"ranks": ranks, "grid": grid, "threads": threads, "workdir": workdir,
            "wall_s": round(wall, 1),
            "cpu_s": round(cpu, 1), "triangles": report["totals"]["triangles"],
            "peak_rss_mb": [round(r["peak_rss_bytes"] / 2**20) for r in report["ranks"]]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", default=None)
    p.add_argument("--grid", default="4x4")
    p.add_argument("--resolution", type=float, default=0.15)
    p.add_argument("--json", default=os.path.join(REPO, "benchmarks", "results", "scaling.json"))
    args = p.parse_args(argv)
    work = tempfile.mkdtemp(prefix="mpirecon-scaling-")
    store = args.store
    if store is None:
        store = example_store(work)
    cores = os.cpu_count() or 1
    rows = [run(store, work, 1, "1x1", args.resolution, cores)]  # one process, all cores
    for ranks in (1, 2, 4):
        rows.append(run(store, work, ranks, args.grid, args.resolution, 1))
    # finished surfaces on disk instead of in memory until the merge
    rows.append(run(store, work, 2, args.grid, args.resolution, 1, workdir=True))
    single, one = rows[0], rows[1]
    print(f"{'run':<38} {'wall s':>7} {'cpu s':>7} {'speedup':>8} {'triangles':>10}  peak RSS MB")
    for r in rows:
        name = (f"1 process, {r['threads']} threads, 1x1" if r["grid"] == "1x1"
                else f"{r['ranks']} rank(s) x 1 thread, {r['grid']}"
                + (" --workdir" if r["workdir"] else ""))
        print(f"{name:<38} {r['wall_s']:>7} {r['cpu_s']:>7} "
              f"{one['wall_s'] / r['wall_s']:>8.2f} {r['triangles']:>10}  {r['peak_rss_mb']}")
    two = rows[2]
    print(f"\n2 ranks vs 1 rank (same {args.grid}): speedup {one['wall_s'] / two['wall_s']:.2f} "
          "(target 1.8)")
    print(f"2 ranks x 1 thread vs one process x {cores} threads: wall "
          f"{two['wall_s'] / single['wall_s']:.2f}x (target <= 0.8), CPU "
          f"{two['cpu_s'] / single['cpu_s']:.2f}x (target <= 1.3)")
    k2 = int(args.grid.split("x")[0]) * int(args.grid.split("x")[1])
    idle = 95  # MB: the measured peak of a rank that owns no chunk (docs/performance.md)
    bound = single["peak_rss_mb"][0] / k2 * 1.5 + idle
    print(f"per-rank peak RSS bound (single / {k2}) x 1.5 + idle rank {idle} MB = {bound:.0f} "
          f"MB; 2 ranks: {max(two['peak_rss_mb'])} MB, with --workdir: "
          f"{max(rows[-1]['peak_rss_mb'])} MB")
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(rows, fh, indent=2)
    return rows


if __name__ == "__main__":
    main()
