"""Seam benchmark: chunked meshes against one single-chunk mesh at the same finest cell size.

For each grid and each merge method (the default "zip" and the seed's "crop"), runs
``mpirecon reconstruct`` under mpirun (the default solver: one distributed solve; with
``--extra "--solver open3d"`` the chunks solved alone, clipped and zipped), then measures on the
merged PLY:
  - open boundary edges whose midpoint lies within 0.5 m of an interior seam line, against
    the single-chunk mesh's count near the same lines (target: at most 1.1x); of them, with
    chunks solved alone, those on the seam planes that zipping left open (the report's
    per-seam open_border_edges and open_strip_edges); the rest are the chunks' own hole
    borders near the lines,
  - non-manifold edges (target: no more than the single-chunk mesh's plus 1%),
  - the distance between the two meshes, in cell widths (targets: mean < 1, p95 < 3).
Prints a table and writes JSON.

    python benchmarks/seam_benchmark.py [--store S.h5] [--resolution 0.2] [--ranks 2]
        [--grids 2x2,3x3,4x1] [--splits uniform] [--merges zip,crop] [--json benchmarks/results/seams_chunk_by_chunk.json]
        [--extra "--overlap 0.1"]

With ``--splits uniform,balanced`` each grid also runs as a k-d split; its seams (each column
its own rows) are counted from the run's own grid lines.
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

from benchlib import example_store, print_table, run_mpirecon, seam_comparison, write_json  # noqa: E402

from mpirecon.geometry.grid import interior_seams, parse_grid  # noqa: E402
from mpirecon.merge.quality import seam_lines  # noqa: E402
from mpirecon.output.read import read_mesh  # noqa: E402
from mpirecon.store.format import read_meta  # noqa: E402


def run(store, out, grid, merge, resolution, ranks, threads=1, split="uniform", extra=()):
    report = out.replace(".ply", ".json")
    t0 = time.perf_counter()
    run_mpirecon(ranks, "-q", "reconstruct", store, "-o", out, "--grid", grid, "--merge", merge,
                 "--resolution", resolution, "--threads", threads, "--report", report,
                 "--split", split, *extra, check=True)
    return time.perf_counter() - t0, json.load(open(report))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", default=None, help="point store (default: ingest the example)")
    p.add_argument("--resolution", type=float, default=0.2)
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--grids", default="2x2,3x3,4x1")
    p.add_argument("--merges", default="zip,crop")
    p.add_argument("--splits", default="uniform")
    p.add_argument("--json", default=None)
    p.add_argument("--extra", default="",
                   help="more reconstruct options for every run, the single one included "
                        "(e.g. '--overlap 0.1')")
    args = p.parse_args(argv)
    extra = args.extra.split()
    work = tempfile.mkdtemp(prefix="mpirecon-seams-")
    store = args.store
    if store is None:
        store = example_store(work)
    meta = read_meta(store)
    cell = args.resolution
    single_path = os.path.join(work, "single.ply")
    t_single, _ = run(store, single_path, "1x1", "zip", cell, args.ranks, extra=extra)
    single = read_mesh(single_path)
    single_components = json.load(open(single_path.replace(".ply", ".json")))["quality"][
        "components"]
    rows = []
    for grid, split, merge in [(g, s, m) for g in args.grids.split(",")
                               for s in args.splits.split(",") for m in args.merges.split(",")]:
        nx, ny = parse_grid(grid)
        path = os.path.join(work, f"{grid}-{split}-{merge}.ply")
        seconds, report = run(store, path, grid, merge, cell, args.ranks, split=split,
                              extra=extra)
        lines = report["resolved"]["grid_lines"]
        seams = (seam_lines(meta.bbox_xy, nx, ny) if split == "uniform"
                 else interior_seams((lines["x"], lines["y"])))
        fig, ref, compared = seam_comparison(read_mesh(path), single, seams, cell)
        rows.append({
            "grid": grid, "split": split, "merge": merge, "ranks": args.ranks,
            "seconds": round(seconds, 1),
            "single_seconds": round(t_single, 1), "cell": cell, **fig,
            "single_boundary_edges_near_seams": ref["boundary_edges_near_seams"],
            "single_non_manifold_edges": ref["non_manifold_edges"], **compared,
            "largest_seam_gap": max([s["largest_gap"] for s in report["seams"]], default=0),
            # of the near-seam open edges, those on the seam planes that zipping left (chunks
            # solved alone; a distributed solve's cut has no seam planes)
            "open_on_seam_planes": (sum(s["open_border_edges"] + s["open_strip_edges"]
                                        for s in report["seams"])
                                    if merge == "zip" and all("open_border_edges" in s
                                                              for s in report["seams"])
                                    else None),
            "solver": report["resolved"].get("solver", {}).get("used", "-"),
            "welded_vertices": report["quality"].get("welded_vertices", 0),
            "components": report["quality"].get("components"),
        })
    head = ["grid", "split", "merge", "solver", "near_seams", "on_planes", "single", "ratio",
            "nonmanif", "single_nm", "dist_mean", "dist_p95", "max_gap_m", "welded",
            "components", "seconds"]
    print(f"single chunk: {single.n_triangles} triangles, {single_components} components, "
          f"{t_single:.1f} s, cell {cell} m, {args.ranks} ranks")
    print_table(head, [[r["grid"], r["split"], r["merge"], r["solver"],
                        r["boundary_edges_near_seams"],
                        "-" if r["open_on_seam_planes"] is None else r["open_on_seam_planes"],
                        r["single_boundary_edges_near_seams"], r["near_seam_ratio"],
                        r["non_manifold_edges"], r["single_non_manifold_edges"],
                        r["distance_mean_cells"], r["distance_p95_cells"],
                        r["largest_seam_gap"], r["welded_vertices"], r["components"],
                        r["seconds"]] for r in rows])
    write_json(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
