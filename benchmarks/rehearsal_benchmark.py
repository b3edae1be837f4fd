"""The seed's scale rehearsed on this machine (issue 37): a synthetic survey solved end to end by
the default path with the reference job's layout, 2^11 partitions and 1,309 slabs, below an
octree two levels deeper, every stage and step of the solver's server timed with its memory,
the files counted; then the same survey with the slabs its plan gives it by default, and the two
meshes compared.

    python benchmarks/rehearsal_benchmark.py [--copies 28] [--keep 0.1] [--resolution 0.8]
        [--slabs 1309] [--ranks 2] [--keep-dir DIR] [--json PATH] [--print]

The survey: ``copies`` mirrored copies of the example block in one row (ingest_benchmark.
make_input), each keeping a share ``keep`` of the block's points: 4,200 m by 100 m and 1.1 M
points by default. At 0.8 m the solver's cube is 2^13 cells a side and the data spans 1,314 of
its 2^11 partitions, so --solver-slabs 1309 makes the plan choose 2^11 partitions, as it does
for the reference job (docs/performance.md, "Projection to 1.18 billion points"), and leaves
the clients two levels of the octree below them (the reference job: about four). On 2 ranks
each client solves about 655 slabs, one after the other, oversubscribed on 2 cores.

What is counted as files made: the partition files the clients say they made (their logs),
each slab's mesh as its client wrote it into the solve's folder and its slab file: upstream's
solver would have made slabs x 2^p partition files and a temporary polygon file per slab.
The server's figures are its own log's (--verbose, --performance: each step's seconds and its
peak so far, poissonrecon/phases.server_phases); the processes' peaks are sampled by the ranks
(poissonrecon/processes.py). Writes benchmarks/results/rehearsal.json; takes 15-30 minutes.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import sys
import tempfile

from benchlib import REPO, mesh_distances, print_table, write_json
from solve_scale_benchmark import ingest_city, run_case

sys.path.insert(0, REPO)

MB = 1e6
RESULTS = os.path.join(REPO, "benchmarks", "results", "rehearsal.json")


def solved(store: str, work: str, label: str, args, slabs: int | None) -> dict:
    """One default run (--solver-slabs ``slabs``, or the plan's): run_case's figures with the
    server's phases, the files made and the solver's stages from the report."""
    extra = ["--solver-slabs", str(slabs)] if slabs else []
    row = run_case(store, work, label, args.ranks, f"{args.copies}x1", args.resolution,
                   extra=extra)
    row["keep"] = args.keep
    with open(os.path.join(work, f"{label}.json")) as fh:
        report = json.load(fh)
    solve = report["resolved"]["distributed_solve"]
    row["server_phases"] = solve["server_phases"]
    row["server_load_balance"] = solve["server_load_balance"]
    row["slab_files"] = solve["slab_files"]
    row["files_made"] = {
        "partition_files": solve["partition_files_made"],
        "partition_files_read": solve["partition_files_read"],
        "slab_meshes_of_the_clients": solve["slabs"], "slab_files": solve["slabs"],
        "upstream_partition_files": solve["slabs"] * 2 ** solve["partition_depth"],
        "upstream_polygon_files": solve["slabs"]}
    row.update(padding_figures(solve))
    from mpirecon.parallel.timeline import stage_seconds

    row["stages_s"] = {name: round(most, 1)
                       for name, (most, _) in stage_seconds(report["timeline"]).items()}
    return row


def padding_figures(solve: dict) -> dict:
    """What the clients read, from their logs (the report's client_slabs): the slabs' own
    points and their padding's (4 partitions a side), in all and for the largest slab, and
    the octree nodes of the largest."""
    slabs = solve["client_slabs"]
    own = sum(s.get("points", 0) for s in slabs)
    padding = sum(s.get("padding_points", 0) for s in slabs)
    largest = max(slabs, key=lambda s: s.get("points", 0) + s.get("padding_points", 0))
    return {"slab_points_total": own, "padding_points_total": padding,
            "padded_over_own": round((own + padding) / max(own, 1), 3),
            "largest_padded_slab": {k: largest.get(k) for k in
                                    ("slab", "points", "padding_points", "nodes")}}


def compared(a: dict, b: dict, store: str, cell: float) -> dict:
    """The two meshes against each other (benchlib.mesh_distances) and against the survey's
    points."""
    from mpirecon.cli.evaluate import evaluate_cli
    from mpirecon.output.read import read_mesh

    return {**mesh_distances(read_mesh(a["mesh"]), read_mesh(b["mesh"]), cell, digits=4),
            "accuracy": {a["label"]: evaluate_cli(a["mesh"], store, 200_000),
                         b["label"]: evaluate_cli(b["mesh"], store, 200_000)}}


def phase_table(row: dict) -> None:
    """The server's stages and steps: seconds, its resident set sampled in the step, the
    bytes it moved. (The stages' peaks in its log are ru_maxrss, which carries the rank's
    peak across the exec that started it: not printed.)"""
    said = row["server_load_balance"] or {}
    rows = []
    for phase in row["server_phases"]:
        rows.append([phase["name"], phase["seconds"],
                     round(phase["server_rss_bytes"] / MB) if "server_rss_bytes" in phase
                     else "", round(phase["bytes"] / MB, 2) if "bytes" in phase else ""])
        if phase["name"] == "partition" and said:
            rows.append(["  of which the load balance", round(said["seconds"], 4),
                         f"{said['peak_bytes'] / MB:.1f} held", ""])
    print_table(["server phase", "s", "server RSS MB", "MB moved"], rows)
    print(f"the server's peak (sampled by its rank): {row['server_peak_mb']} MB")


def summary(rows: list[dict]) -> None:
    print_table(["run", "slabs", "2^p", "wall s", "solve s", "server MB", "largest client MB",
                 "largest rank MB", "job MB", "partition files (upstream's)", "triangles"],
                [[r["label"], r["slabs"], r["partition_depth"], r["wall_s"],
                  round(r["seconds_solve"], 1), r["server_peak_mb"], max(r["client_peaks_mb"]),
                  max(r["rank_peaks_mb"]), r["job_peak_mb"],
                  f"{r['files_made']['partition_files']} "
                  f"({r['files_made']['upstream_partition_files']})", r["triangles"]]
                 for r in rows if "label" in r])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=28)
    parser.add_argument("--keep", type=float, default=0.1)
    parser.add_argument("--resolution", type=float, default=0.8)
    parser.add_argument("--slabs", type=int, default=1309)
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--keep-dir", default=None)
    parser.add_argument("--json", default=RESULTS)
    parser.add_argument("--print", action="store_true",
                        help="print the tables of the results in --json, run nothing")
    args = parser.parse_args(argv)
    if args.print:
        with open(args.json) as fh:
            saved = json.load(fh)
        phase_table(saved["runs"][0])
        summary(saved["runs"])
        print(json.dumps(saved["meshes_compared"], indent=1))
        return
    work = args.keep_dir or tempfile.mkdtemp(prefix="mpirecon-rehearsal-")
    os.makedirs(work, exist_ok=True)
    try:
        store, points = ingest_city(work, args.copies, args.copies, args.ranks, mirrored=True,
                                    keep=args.keep)
        rehearsal = solved(store, work, f"slabs-{args.slabs}", args, args.slabs)
        phase_table(rehearsal)
        default = solved(store, work, "plan-default", args, None)
        both = compared(rehearsal, default, store, args.resolution)
        rows = [rehearsal, default]
        summary(rows)
        print(json.dumps(both, indent=1))
        for r in rows:
            r.pop("mesh")
        write_json(args.json, {"measured": datetime.date.today().isoformat(),
                               "survey": {"copies": args.copies, "keep": args.keep,
                                          "points": points,
                                          "resolution": args.resolution,
                                          "ranks": args.ranks},
                               "runs": rows, "meshes_compared": both})
    finally:
        if not args.keep_dir:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
