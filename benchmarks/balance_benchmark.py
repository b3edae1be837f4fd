"""Load balance on a deliberately uneven cloud: uniform, balanced and cost splits.

The cloud: the Montpellier block tiled 3 x 3, the corner tile at full density (a dense
district) and the other eight thinned to one point in ten. Each grid is reconstructed with
``--split uniform``, ``balanced`` and ``cost`` on the same ranks (one thread each), side by side
in one invocation; the table gives, per run, the wall time, the chunks' points (largest / mean),
each rank's busy seconds (its chunks' surfaces, from the report) and the makespan divided by the
mean per-rank busy time (1.00 is perfect balance).

    .venv/bin/python benchmarks/balance_benchmark.py [--grids 2x1,2x2,3x3] [--ranks 2]
        [--resolution 0.3] [--json benchmarks/results/balance.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import REPO, example_store, run_mpirecon  # noqa: E402

sys.path.insert(0, REPO)


def uneven_store(folder: str) -> str:
    from mpirecon.geometry.grid import Box
    from mpirecon.store.format import read_meta
    from mpirecon.store.ingest import ingest
    from mpirecon.store.reader import StoreReader

    meta = read_meta(example_store(folder))
    x0, y0, x1, y1 = meta.bbox_xy
    with StoreReader(meta) as reader:
        xyz = reader.read_box(Box(x0, y0, x1, y1, closed_x=True, closed_y=True)).xyz
    rng = np.random.default_rng(0)
    width, height = (x1 - x0) * 1.02, (y1 - y0) * 1.02
    tiles = []
    for ty in range(3):
        for tx in range(3):
            part = xyz if (tx, ty) == (0, 0) else xyz[rng.random(len(xyz)) < 0.1]
            tiles.append(part + np.array([tx * width, ty * height, 0.0]))
    path = os.path.join(folder, "uneven.npy")
    np.save(path, np.concatenate(tiles))
    store = os.path.join(folder, "uneven.h5")
    ingest([path], store)
    return store


def run(store, grid, split, ranks, resolution, folder):
    report = os.path.join(folder, f"r-{grid}-{split}.json")
    start = time.perf_counter()
    proc = run_mpirecon(ranks, "reconstruct", store, "-o", os.path.join(folder, "m.ply"),
                        "--grid", grid, "--split", split, "--resolution", resolution,
                        "--threads", 1, "--report", report, "-q",
                        # the chunk-by-chunk solve, whose balance this measures
                        "--solver", "open3d", capture_output=True,
                        text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-3000:])
    r = json.load(open(report))
    points = np.array([c["points"] for c in r["chunks"]], float)
    busy = [rank["busy_seconds"] for rank in r["ranks"]]
    return {"grid": grid, "split": split, "ranks": ranks, "wall_s": round(wall, 1),
            "chunk_points_max_over_mean": round(float(points.max() / points.mean()), 2),
            "busy_s": busy, "makespan_over_mean_busy": round(max(busy) / np.mean(busy), 3),
            "triangles": r["totals"]["triangles"],
            "open_edges_near_seams": r["quality"]["open_edges_near_seams"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--grids", default="2x1,2x2,3x3")
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--resolution", type=float, default=0.3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        store = uneven_store(folder)
        for grid in args.grids.split(","):
            for split in ("uniform", "balanced", "cost"):
                rows.append(run(store, grid, split, args.ranks, args.resolution, folder))
                print(json.dumps(rows[-1]), flush=True)
    print(f"\n{'grid':>5} {'split':>9} {'wall s':>7} {'points max/mean':>16} "
          f"{'busy s per rank':>22} {'makespan/mean busy':>19}")
    for r in rows:
        busy = " ".join(f"{b:.1f}" for b in r["busy_s"])
        print(f"{r['grid']:>5} {r['split']:>9} {r['wall_s']:>7} "
              f"{r['chunk_points_max_over_mean']:>16} {busy:>22} "
              f"{r['makespan_over_mean_busy']:>19}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
