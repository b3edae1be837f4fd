"""Who writes the slab files (solver patch level 6): the example block solved by the default path
with N slabs, each client writing its own slab's file, against upstream's merge
(MPIRECON_SLAB_FILES=upstream: the server reads every slab's mesh and writes every slab file),
alternating, best of R: the server's merge stage (seconds), the bytes of slab files it would
copy, the server's peak, the whole run, and whether the two meshes are the same bytes.

    python benchmarks/slab_files_benchmark.py [--slabs 8,128] [--repeats 2] [--json PATH]

Writes benchmarks/results/slab_files.json. A few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import shutil
import sys
import tempfile

from benchlib import REPO, example_store, print_table, run_measured, write_json

sys.path.insert(0, REPO)

from mpirecon.poissonrecon.programs import SLAB_FILES_ENV  # noqa: E402

RESULTS = os.path.join(REPO, "benchmarks", "results", "slab_files.json")
WAYS = ("clients", "upstream")


def one_run(store: str, work: str, slabs: int, way: str) -> dict:
    mesh, report_path = os.path.join(work, f"{way}-{slabs}.ply"), os.path.join(work, "r.json")
    os.environ[SLAB_FILES_ENV] = way
    try:
        proc, wall, _ = run_measured(2, "reconstruct", store, "-o", mesh, "--grid", "2x2",
                                     "--threads", 1, "--solver", "distributed",
                                     "--solver-slabs", slabs, "--report", report_path, "-q")
    finally:
        del os.environ[SLAB_FILES_ENV]
    if proc.returncode != 0:
        sys.exit(proc.stderr[-3000:])
    with open(report_path) as fh:
        solve = json.load(fh)["resolved"]["distributed_solve"]
    merge = [p for p in solve["server_phases"] if p["name"] == "merge"]
    said = solve["slab_files"]
    with open(mesh, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()
    os.remove(mesh)
    return {"way": way, "slabs": slabs, "wall_s": round(wall, 1),
            "merge_s": merge[0]["seconds"], "written_by": said["written_by"],
            # float32 x y z density per vertex; a count and three int32 per triangle
            "slab_file_bytes": said["vertices"] * 16 + said["faces"] * 16,
            "server_peak_mb": round(solve["server_peak_rss_bytes"] / 1e6),
            "mesh_sha256": digest}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slabs", default="8,128")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", default=RESULTS)
    args = parser.parse_args(argv)
    work = tempfile.mkdtemp(prefix="mpirecon-slab-files-")
    try:
        store = example_store(work)
        rows = []
        for slabs in [int(s) for s in args.slabs.split(",")]:
            runs = {way: [] for way in WAYS}
            for _ in range(args.repeats):  # alternating: the machine's noise hits both
                for way in WAYS:
                    runs[way].append(one_run(store, work, slabs, way))
            for way in WAYS:
                best = min(runs[way], key=lambda r: r["merge_s"])
                best["merge_s_all"] = [r["merge_s"] for r in runs[way]]
                best["wall_s_all"] = [r["wall_s"] for r in runs[way]]
                rows.append(best)
            digests = {r["mesh_sha256"] for way in WAYS for r in runs[way]}
            for row in rows[-2:]:
                row["same_mesh_bytes"] = len(digests) == 1
        print_table(["slabs", "written by", "merge s", "slab MB", "server MB", "wall s",
                     "same bytes"],
                    [[r["slabs"], r["written_by"], r["merge_s"],
                      round(r["slab_file_bytes"] / 1e6, 1), r["server_peak_mb"], r["wall_s"],
                      "yes" if r["same_mesh_bytes"] else "no"] for r in rows])
        write_json(args.json, {"measured": datetime.date.today().isoformat(), "runs": rows})
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
