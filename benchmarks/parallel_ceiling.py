"""How fast two ranks could be on this machine at best, against the single process of
issue 21 (benchmarks/single_process.py: read, normals, Open3D's Poisson, trim, write).

The issue's 0.8x target supposes that two ranks, each doing half the work at one thread's
speed, would take 0.71x the two-thread process. That holds only if two processes running at
once each keep one thread's speed. This measures it, per block, alternating, best of
--repeats:

- T1: the single process with 1 thread, alone;
- T2: the single process with 2 threads (the issue's reference);
- Tc: two copies of the 1-thread process started together (the later one to finish).

A perfect split of the work in two halves, with nothing added (no overlap, no padding, no
start-up, no merge), run as two processes at once, would take about Tc / 2: the ceiling. Its
ratio to T2, Tc / (2 T2), is the best a 2-rank run can reach against the reference here, with
any solver as fast as Open3D's; and 2 T1 / Tc the best speedup from 1 rank to 2 (the issue
asks 1.8). Not part of the test suite; about 7 minutes on 2 cores.

    python benchmarks/parallel_ceiling.py [--repeats 3] [--blocks montpellier,autzen]
                                          [--json benchmarks/results/parallel_ceiling.json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

from benchlib import REPO, print_table, write_json
from speed_benchmark import BLOCKS

SINGLE = os.path.join(REPO, "benchmarks", "single_process.py")
TARGET = 0.8  # issue 21: the default on 2 ranks at most 0.8x the 2-thread process
SPEEDUP = 1.8  # ... and 1 rank to 2 at least this


def single(tiles: list[str], threads: int, mesh: str) -> subprocess.Popen:
    # its messages to a file: two processes at once must not wait on each other's pipe
    with open(mesh + ".log", "w") as log:
        return subprocess.Popen([sys.executable, SINGLE, *tiles, "-o", mesh, "--depth", "10",
                                 "--threads", str(threads)],
                                stdout=subprocess.DEVNULL, stderr=log)


def finished(procs: list[subprocess.Popen], began: float) -> float:
    """Wall seconds until the last of ``procs`` ended (each checked for success)."""
    last = 0.0
    for proc in procs:
        proc.wait()
        last = max(last, time.perf_counter() - began)
        if proc.returncode != 0:
            mesh = proc.args[proc.args.index("-o") + 1]
            with open(mesh + ".log") as log:
                raise SystemExit(f"{' '.join(proc.args)} failed ({proc.returncode}):\n"
                                 f"{log.read()[-3000:]}")
    return last


def measure(tiles: list[str], how: str, folder: str) -> float:
    began = time.perf_counter()
    if how == "T1":
        procs = [single(tiles, 1, os.path.join(folder, "t1.ply"))]
    elif how == "T2":
        procs = [single(tiles, 2, os.path.join(folder, "t2.ply"))]
    else:  # two 1-thread processes at once, each on the whole block
        procs = [single(tiles, 1, os.path.join(folder, f"c{i}.ply")) for i in range(2)]
    return finished(procs, began)


def bench_block(block: str, repeats: int, folder: str) -> dict:
    ways = ["T1", "T2", "Tc"]
    best: dict[str, float] = {}
    for repeat in range(repeats):
        for how in ways if repeat % 2 == 0 else reversed(ways):  # alternating
            wall = measure(BLOCKS[block], how, folder)
            print(f"  {block} {how} (repeat {repeat + 1}): {wall:.2f} s", flush=True)
            best[how] = min(best.get(how, wall), wall)
    t1, t2, tc = best["T1"], best["T2"], best["Tc"]
    return {"block": block, "t1_s": round(t1, 2), "t2_s": round(t2, 2), "tc_s": round(tc, 2),
            "two_threads_speedup": round(t1 / t2, 3), "two_at_once_slowdown": round(tc / t1, 3),
            "ceiling_over_t2": round(tc / (2 * t2), 3),
            "ceiling_speedup_1_to_2": round(2 * t1 / tc, 3)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--blocks", default="montpellier,autzen")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="mpirecon-ceiling-") as folder:
        for block in args.blocks.split(","):
            rows.append(bench_block(block, args.repeats, folder))
    print_table(["block", "T1 (1 thread)", "T2 (2 threads)", "Tc (two 1-thread at once)",
                 "T1 / T2", "Tc / T1", f"ceiling Tc / (2 T2) (target {TARGET})",
                 f"ceiling 2 T1 / Tc (target {SPEEDUP})"],
                [[r["block"], r["t1_s"], r["t2_s"], r["tc_s"], r["two_threads_speedup"],
                  r["two_at_once_slowdown"], r["ceiling_over_t2"], r["ceiling_speedup_1_to_2"]]
                 for r in rows])
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
