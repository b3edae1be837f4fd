"""Scale: a synthetic city of at least 50 million points reconstructed on the ranks of this
machine, with each rank's peak RSS, the time, points per second per core, and a projection to
the seed's 1.18 billion points on 36 chunks.

The city: COPIES jittered copies of the Montpellier block (405,937 points each) laid out
COLUMNS across (benchmarks/ingest_benchmark.py makes them, one LAZ per copy). It is ingested on
RANKS ranks, `mpirecon plan --max-memory-per-rank` chooses the grid (with --workdir: finished
chunks wait on disk), and the reconstruction runs with that grid, one thread per rank. Writes
JSON. Not part of the test suite; about 25 minutes on a 2-core machine at the defaults.

    python benchmarks/scale_benchmark.py [--copies 124] [--columns 12] [--ranks 2]
        [--resolution 0.4] [--memory 4GB] [--keep DIR] [--json benchmarks/results/scale.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

from benchlib import REPO, run_mpirecon
from ingest_benchmark import make_input


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--copies", type=int, default=124)
    p.add_argument("--columns", type=int, default=12)
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--resolution", type=float, default=0.4)
    p.add_argument("--memory", default="4GB")
    p.add_argument("--keep", default=None, help="keep the inputs, store and mesh here")
    p.add_argument("--json", default=os.path.join(REPO, "benchmarks", "results", "scale.json"))
    args = p.parse_args(argv)
    work = args.keep or tempfile.mkdtemp(prefix="mpirecon-scale-")
    os.makedirs(work, exist_ok=True)
    result = {"copies": args.copies, "ranks": args.ranks, "resolution": args.resolution,
              "memory_per_rank": args.memory}
    try:
        t0 = time.perf_counter()
        paths, total = make_input(work, args.copies, args.columns)
        result["points"] = total
        print(f"input: {len(paths)} LAZ files, {total:,} points "
              f"(made in {time.perf_counter() - t0:.0f} s)", flush=True)
        store = os.path.join(work, "city.h5")
        t0 = time.perf_counter()
        proc = run_mpirecon(args.ranks, "ingest", *paths, "-o", store, capture_output=True,
                            text=True)
        if proc.returncode != 0:
            sys.exit(proc.stderr[-3000:])
        result["ingest_s"] = round(time.perf_counter() - t0, 1)
        print(f"ingest on {args.ranks} ranks: {result['ingest_s']} s", flush=True)
        for path in paths:  # the store holds them now; keep the disk for the mesh
            os.remove(path)
        plan_json = os.path.join(work, "plan.json")
        plan = subprocess.run([sys.executable, "-m", "mpirecon", "plan", store,
                               "--max-memory-per-rank", args.memory, "--resolution",
                               str(args.resolution), "--ranks", str(args.ranks),
                               "--with-workdir", "--json", plan_json],
                              capture_output=True, text=True, check=True).stdout
        grid = re.search(r"--grid (\d+x\d+)", plan).group(1)
        planned = json.load(open(plan_json))
        result.update(grid=grid, predicted_rank_peaks_mb=[round(v / 1e6) for v in
                                                          planned["rank_peaks"]],
                      predicted_cpu_s=round(sum(c["seconds"] for c in planned["chunks"])))
        print(f"plan: grid {grid}, predicted rank peaks {result['predicted_rank_peaks_mb']} MB,"
              f" {result['predicted_cpu_s']} CPU s", flush=True)
        report_path = os.path.join(work, "report.json")
        t0 = time.perf_counter()
        proc = run_mpirecon(args.ranks, "reconstruct", store, "-o",
                            os.path.join(work, "city-mesh.h5"), "--grid", grid,
                            "--resolution", args.resolution, "--threads", 1, "--workdir",
                            os.path.join(work, "W"), "--report", report_path, "-q",
                            capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(proc.stderr[-3000:])
        report = json.load(open(report_path))
        busy = sum(r["busy_seconds"] for r in report["ranks"])
        result.update(
            wall_s=round(wall, 1), busy_s=round(busy, 1),
            peak_rss_mb=[round(r["peak_rss_bytes"] / 1e6) for r in report["ranks"]],
            peak_rss_before_merge_mb=[round(r["peak_rss_before_merge_bytes"] / 1e6)
                                      for r in report["ranks"]],
            triangles=report["totals"]["triangles"],
            points_per_second_per_core=round(total / wall / args.ranks))
        # the seed's 1.18 billion points on 36 chunks, one chunk per core, at this rate
        seed_points, seed_chunks = 1.18e9, 36
        result["projection_36_chunks_s"] = round(seed_points / seed_chunks
                                                 / result["points_per_second_per_core"])
        print(json.dumps(result, indent=1))
        print(f"\n{total:,} points on {args.ranks} ranks, grid {grid}: {wall:.0f} s, peak RSS "
              f"per rank {result['peak_rss_mb']} MB (limit {args.memory}), "
              f"{result['points_per_second_per_core']:,} points/s per core; 1.18 billion points "
              f"on 36 chunks (one core each) at this rate: about "
              f"{result['projection_36_chunks_s']} s")
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=1)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
