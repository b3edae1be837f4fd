"""Speed benchmark (issue 21): mpirecon on one machine against the obvious alternative, one
Open3D process with two threads (benchmarks/single_process.py), side by side, alternating,
best of N, on real blocks of two cities:

    single      one process: read the tiles, kNN normals, Open3D Poisson depth 10 over the
                block, 2 threads, 2% density trim, write
    default 2   mpirun -n 2 mpirecon reconstruct --grid 2x2 --depth 9 --threads 1 (the
                distributed solve)
    default 1   the same on 1 rank (the same slabs: they come from the data)
    tiles 2     default 2 end to end from the LAZ tiles: the run ingests them first, with its
                own ranks, into a new store (counted in its time, as the single process
                counts its reading of the tiles)
    open3d 2    the same on 2 ranks with --solver open3d (each chunk solved alone)

For each run: wall time (the launcher's, start-up included), the whole job's memory (the
largest sum of the proportional set sizes, PSS, of every process of the run's tree: mpirun,
the ranks, the solver's server and clients) and its largest process (the largest VmHWM), the
time outside the solve (wall less the longest rank's "solve" span in the report's timeline),
stage by stage (outside_stages: each stage's longest rank, and the start-up and exit around
the timeline), and the distance from every input point to the mesh (mpirecon evaluate: mean
and 95th percentile). Prints the table and the ratios the issue asks for; writes JSON.

    python benchmarks/speed_benchmark.py [--repeats 3] [--blocks montpellier,autzen]
        [--json benchmarks/results/speed.json] [--other-programs DIR] [--runs single,default 2]

``--other-programs DIR`` adds "default 2 other": the default run with the solver's programs
in DIR (MPIRECON_POISSONRECON), e.g. an earlier build kept aside, in the same rounds.
``--runs`` keeps only the named runs (the ratios need single, default 1, default 2 and
open3d 2).

Montpellier: examples/data/montpellier (six IGN LiDAR HD tiles, 405,937 points). Autzen
(Eugene, Oregon): tests/data/autzen_trim.laz (PDAL's test block, 110,000 points, US survey
feet; provenance in tests/data/README.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchlib import (  # noqa: E402
    AUTZEN_TILES,
    EXAMPLE_TILES,
    JobMemory,
    mpi_env,
    print_table,
    write_json,
)

from mpirecon.parallel.timeline import stage_seconds  # noqa: E402

BLOCKS = {"montpellier": EXAMPLE_TILES, "autzen": AUTZEN_TILES}
RECONSTRUCT = ("--grid", "2x2", "--depth", "9", "--threads", "1", "-q")
RUNS = {  # name: (ranks, extra arguments); ranks 0: the single process
    "single": (0, ()),
    "default 2": (2, ()),
    "default 1": (1, ()),
    "tiles 2": (2, ()),
    "open3d 2": (2, ("--solver", "open3d")),
}


OTHER = "default 2 other"  # the default run with --other-programs' build of the solver


def measured(cmd: list[str], env: dict) -> tuple[float, dict]:
    """Run ``cmd`` with its process tree's memory followed: (wall seconds, memory)."""
    began = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    memory = JobMemory(proc.pid, interval=0.1, pss=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - began
    figures = memory.stop()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{out}\n{err}")
    return wall, figures


def command(name: str, tiles: list[str], store: str, mesh: str, report: str) -> list[str]:
    ranks, extra = RUNS[name]
    if ranks == 0:
        return [sys.executable, os.path.join(REPO, "benchmarks", "single_process.py"),
                *tiles, "-o", mesh, "--depth", "10", "--threads", "2"]
    inputs = [store]
    if name == "tiles 2":  # a new store each time: the ingest is part of the run
        fresh = mesh.replace(".ply", ".store.h5")
        if os.path.exists(fresh):
            os.remove(fresh)
        inputs = [*tiles, "--store", fresh]
    return ["mpirun", "-n", str(ranks), "--bind-to", "none", sys.executable, "-m", "mpirecon",
            "reconstruct", *inputs, "-o", mesh, *RECONSTRUCT, *extra, "--report", report]


def timeline(report: str) -> list[dict]:
    """The rows of a report's timeline."""
    with open(report) as fh:
        return json.load(fh).get("timeline", [])


def outside_stages(rows: list[dict], wall: float) -> dict[str, float]:
    """The run's time outside the solve, stage by stage: each stage's seconds on its longest
    rank (the timeline's ``rows``; the solver's own phases left out), and "start-up and exit",
    the wall less the timeline's span (the launcher, Python and its imports, MPI's start, the
    report's writing, the exit)."""
    out = {name: round(most, 3) for name, (most, _) in stage_seconds(rows).items()
           if name != "solve" and not name.startswith("solver:")}
    out["start-up and exit"] = round(wall - max((r["end"] for r in rows), default=0.0), 3)
    return out


def solve_seconds(rows: list[dict]) -> float | None:
    """The longest rank's time in the distributed solve, from the timeline's ``rows``."""
    most, _ = stage_seconds(rows).get("solve", (None, None))
    return most


def accuracy(mesh: str, store: str) -> dict:
    """Distances from every input point to the mesh (mpirecon evaluate)."""
    out = subprocess.run([sys.executable, "-m", "mpirecon", "evaluate", mesh, store,
                          "--sample", "100000000", "-q"], env=mpi_env(), check=True,
                          capture_output=True, text=True).stdout
    got = json.loads(out)
    return {"mean": got["distance_mean"], "p95": got["distance_p95"],
            "points": got["points_sampled"]}


def bench_block(block: str, repeats: int, folder: str, runs: list[str],
                other_programs: str | None = None) -> list[dict]:
    tiles = BLOCKS[block]
    store = os.path.join(folder, f"{block}.h5")
    subprocess.run([sys.executable, "-m", "mpirecon", "ingest", *tiles, "-o", store, "-q"],
                   env=mpi_env(), check=True)
    best: dict[str, dict] = {}
    for repeat in range(repeats):
        names = runs if repeat % 2 == 0 else list(reversed(runs))  # alternating
        for name in names:
            tag = name.replace(" ", "_")
            mesh = os.path.join(folder, f"{block}-{tag}.ply")
            report = os.path.join(folder, f"{block}-{tag}.json")
            env = mpi_env()
            if name == OTHER:
                env["MPIRECON_POISSONRECON"] = other_programs
            wall, memory = measured(command(name, tiles, store, mesh, report), env)
            row = {"block": block, "run": name, "wall_s": round(wall, 2),
                   "job_pss_bytes": memory["job_peak_bytes"],
                   "largest_process_bytes": max(p["peak_bytes"] for p in memory["processes"]),
                   "processes": len(memory["processes"]), "repeat": repeat}
            if name == OTHER:
                row["programs"] = other_programs
            if RUNS[name][0]:
                rows = timeline(report)
                solve = solve_seconds(rows)
                row["solve_s"] = None if solve is None else round(solve, 2)
                row["outside_stages_s"] = outside_stages(rows, wall)
            print(f"  {block} {name} (repeat {repeat + 1}): {wall:.1f} s, "
                  f"{memory['job_peak_bytes'] / 1e6:.0f} MB", flush=True)
            if name not in best or wall < best[name]["wall_s"]:
                best[name] = row
                os.replace(mesh, os.path.join(folder, f"{block}-{tag}-best.ply"))
    for name, row in best.items():
        row["accuracy"] = accuracy(os.path.join(folder, f"{block}-"
                                                f"{name.replace(' ', '_')}-best.ply"), store)
    return list(best.values())


def ratios(rows: list[dict]) -> dict:
    """The issue's figures for one block, from its best runs."""
    by = {r["run"]: r for r in rows}
    if not {"single", "default 1", "default 2", "open3d 2"} <= set(by):
        return ({"default_2_over_other_wall": round(by["default 2"]["wall_s"]
                                                    / by[OTHER]["wall_s"], 3)}
                if {"default 2", OTHER} <= set(by) else {})
    single, two = by["single"], by["default 2"]
    out = {"default_2_over_single_wall": two["wall_s"] / single["wall_s"],
           "default_2_over_single_job_memory": two["job_pss_bytes"] / single["job_pss_bytes"],
           "default_2_largest_over_single": (two["largest_process_bytes"]
                                             / single["largest_process_bytes"]),
           "default_1_over_default_2_wall": by["default 1"]["wall_s"] / two["wall_s"],
           "open3d_2_over_single_wall": by["open3d 2"]["wall_s"] / single["wall_s"]}
    if "tiles 2" in by:
        out["tiles_2_over_single_wall"] = by["tiles 2"]["wall_s"] / single["wall_s"]
    if two.get("solve_s") is not None:
        out["default_2_outside_solve_share"] = (two["wall_s"] - two["solve_s"]) / two["wall_s"]
    if OTHER in by:
        out["default_2_over_other_wall"] = two["wall_s"] / by[OTHER]["wall_s"]
    return {k: round(v, 3) for k, v in out.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--blocks", default="montpellier,autzen")
    ap.add_argument("--json", default=os.path.join(REPO, "benchmarks", "results", "speed.json"))
    ap.add_argument("--other-programs", default=None, metavar="DIR",
                    help="also the default on 2 ranks with the solver's programs in DIR")
    ap.add_argument("--runs", default=",".join(RUNS), help="which runs (comma-separated)")
    args = ap.parse_args(argv)
    runs = [r for r in args.runs.split(",") if r]
    unknown = set(runs) - set(RUNS)
    if unknown:
        ap.error(f"unknown runs {sorted(unknown)}: choose from {', '.join(RUNS)}")
    if args.other_programs:
        RUNS[OTHER] = RUNS["default 2"]
        runs.append(OTHER)
    results = {}
    with tempfile.TemporaryDirectory(prefix="mpirecon-speed-") as folder:
        for block in args.blocks.split(","):
            rows = bench_block(block, args.repeats, folder, runs, args.other_programs)
            results[block] = {"runs": rows, "ratios": ratios(rows)}
    write_json(args.json, results)
    for block, got in results.items():
        print(f"\n{block}: best of {args.repeats}")
        print_table(["run", "wall s", "solve s", "job MB", "largest MB", "processes",
                     "mean", "p95"],
                    [[r["run"], r["wall_s"], r.get("solve_s") or "-",
                      round(r["job_pss_bytes"] / 1e6), round(r["largest_process_bytes"] / 1e6),
                      r["processes"], f"{r['accuracy']['mean']:.4f}",
                      f"{r['accuracy']['p95']:.4f}"] for r in got["runs"]])
        for k, v in got["ratios"].items():
            print(f"  {k}: {v}")
        print_stages(got["runs"])


def print_stages(rows: list[dict]) -> None:
    """The time outside the solve of the default runs, stage by stage (the longest rank's
    seconds, and their share of the run's wall)."""
    runs = [r for r in rows if r.get("outside_stages_s") and r["run"] in ("default 2",
                                                                          "tiles 2")]
    if not runs:
        return
    names = []
    for r in runs:
        names += [n for n in r["outside_stages_s"] if n not in names]
    print("  outside the solve, stage by stage (s, share of the wall):")
    print(f"  {'stage':<28}" + "".join(f"{r['run']:>14}" for r in runs))
    for name in names:
        cells = [(r["outside_stages_s"].get(name, 0.0), r["wall_s"]) for r in runs]
        print(f"  {name[:28]:<28}" + "".join(f"{s:>8.2f} {s / wall:>4.0%}" for s, wall in cells))


if __name__ == "__main__":
    main()
