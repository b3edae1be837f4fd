"""Measure what chunks cost and fit mpirecon.costmodel to it.

Every chunk of every grid x resolution below runs alone in its own process (``reconstruct
--chunks ID --workdir``, one thread), so the process's peak RSS from the report is that chunk's
peak. The script prints per chunk the predicted and measured figures, fits the model's
coefficients by least squares, and prints the fit with each chunk's relative error (in-sample,
and leave-one-configuration-out: each grid x resolution predicted by a fit to the others).

    .venv/bin/python benchmarks/plan_calibration.py [--store S.h5] [--json benchmarks/results/cost_model_data.json]
        [--grids 1x1,2x2,3x3] [--resolutions 0.3,0.2,0.15]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import REPO, example_store, run_mpirecon  # noqa: E402

sys.path.insert(0, REPO)


def measure(store, grid, resolution, work_root):
    from mpirecon.geometry.grid import make_grid, parse_grid
    from mpirecon.planning.costmodel import chunk_costs
    from mpirecon.store.format import read_cell_offsets, read_meta

    meta = read_meta(store)
    nx, ny = parse_grid(grid)
    chunks = make_grid(meta.bbox_xy, nx, ny, 0.05)
    predicted = chunk_costs(meta, read_cell_offsets(meta), chunks, resolution)
    rows = []
    work = os.path.join(work_root, f"w-{grid}-{resolution}")
    for chunk, cost in zip(chunks, predicted):
        report = os.path.join(work_root, f"r-{grid}-{resolution}-{chunk.id}.json")
        proc = run_mpirecon(1, "reconstruct", store, "--grid", grid, "--resolution", resolution,
                            "--threads", "1", "--chunks", chunk.id, "--workdir", work,
                            "--report", report, "-q", capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(proc.stderr[-3000:])
        r = json.load(open(report))
        c = r["chunks"][0]
        rows.append({"grid": grid, "resolution": resolution, "chunk": chunk.id,
                     "points": cost.points, "covered_area": cost.covered_area,
                     "surface_cells": cost.covered_area / resolution ** 2,
                     "measured_peak_rss": r["ranks"][0]["peak_rss_bytes"],
                     "measured_triangles": c["triangles"], "measured_seconds": c["seconds"]})
        print(f"{grid:>5} {resolution:>5} chunk {chunk.id:>2}: {cost.points:>8} points "
              f"{cost.surface_cells:>9.0f} cells  {rows[-1]['measured_peak_rss'] / 1e6:7.0f} MB "
              f"{c['triangles']:>8} triangles {c['seconds']:6.1f} s", flush=True)
    return rows


def refined(rows, cells_per_point):
    from mpirecon.planning.costmodel import refined_cells

    return np.array([refined_cells(r["points"], r["covered_area"], r["resolution"],
                                   cells_per_point) for r in rows])


def fit(rows):
    """Each saturation by a search over a log grid (CELLS_PER_POINT: the smallest relative RSS
    error; TRIANGLE_CELLS_PER_POINT: the smallest triangle error), the coefficients by relative
    least squares at that saturation."""
    grid = np.geomspace(0.05, 200, 81)
    rss_beta = min(grid, key=lambda b: _rms(errors(rows, fit_at(rows, b, b))[:, 0]))
    tri_beta = min(grid, key=lambda b: _rms(errors(rows, fit_at(rows, rss_beta, b))[:, 1]))
    return fit_at(rows, rss_beta, tri_beta)


def _rms(values):
    return float(np.sqrt(np.mean(values ** 2)))


def fit_at(rows, beta, tri_beta):
    n = np.array([r["points"] for r in rows], float)
    s = refined(rows, beta)
    st = refined(rows, tri_beta)
    rss = np.array([r["measured_peak_rss"] for r in rows], float)
    tri = np.array([r["measured_triangles"] for r in rows], float)
    sec = np.array([r["measured_seconds"] for r in rows], float)
    from scipy.optimize import nnls

    # relative least squares (every chunk's error counts alike, small or large), with no
    # negative coefficient: more points or cells never predict less
    scale = np.array([1e8, 1e5, 1e5])  # columns of similar size for the solver
    a = np.column_stack([np.ones_like(n) * scale[0], n * 1e3, s * 1e3]) / rss[:, None]
    rss_coef = nnls(a, np.ones_like(rss))[0] * np.array([scale[0], 1e3, 1e3])
    tri_coef = float(np.sum(st * tri / tri ** 2) / np.sum(st ** 2 / tri ** 2))
    b = np.column_stack([n, s]) / sec[:, None]
    sec_coef = nnls(b * 1e5, np.ones_like(sec))[0] * 1e5
    return {"RSS_BASE": float(rss_coef[0]), "RSS_PER_POINT": float(rss_coef[1]),
            "RSS_PER_CELL": float(rss_coef[2]), "TRIANGLES_PER_CELL": tri_coef,
            "SECONDS_PER_POINT": float(sec_coef[0]), "SECONDS_PER_CELL": float(sec_coef[1]),
            "CELLS_PER_POINT": float(beta), "TRIANGLE_CELLS_PER_POINT": float(tri_beta)}


def errors(rows, c):
    out = []
    for r, s, st in zip(rows, refined(rows, c["CELLS_PER_POINT"]),
                        refined(rows, c["TRIANGLE_CELLS_PER_POINT"])):
        rss = c["RSS_BASE"] + c["RSS_PER_POINT"] * r["points"] + c["RSS_PER_CELL"] * s
        tri = c["TRIANGLES_PER_CELL"] * st
        sec = c["SECONDS_PER_POINT"] * r["points"] + c["SECONDS_PER_CELL"] * s
        out.append((rss / r["measured_peak_rss"] - 1, tri / max(r["measured_triangles"], 1) - 1,
                    sec / max(r["measured_seconds"], 1e-3) - 1))
    return np.array(out)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--store", default=None)
    parser.add_argument("--grids", default="1x1,2x2,3x3")
    parser.add_argument("--resolutions", default="0.3,0.2,0.15")
    parser.add_argument("--json", default=None)
    parser.add_argument("--from-json", default=None, help="refit measurements saved before")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.from_json:
            rows = json.load(open(args.from_json))["rows"]
        else:
            store = args.store or example_store(tmp)
            rows = [row for g in args.grids.split(",") for res in args.resolutions.split(",")
                    for row in measure(store, g, float(res), tmp)]
    coef = fit(rows)
    err = errors(rows, coef)
    configs = sorted({(r["grid"], r["resolution"]) for r in rows})
    held_out = np.full_like(err, np.nan)  # rows no fit without their configuration predicts
    for g, res in configs:  # leave one configuration out
        inside = [i for i, r in enumerate(rows) if (r["grid"], r["resolution"]) == (g, res)]
        others = [r for i, r in enumerate(rows) if i not in inside]
        if len(others) >= 3:
            held_out[inside] = errors([rows[i] for i in inside], fit(others))
    print("\nfitted coefficients (paste into mpirecon/costmodel.py):")
    for k, v in coef.items():
        print(f"  {k} = {v:.4g}")
    print(f"\n{'':>22} {'rss err':>8} {'(held out)':>10} {'tri err':>8} {'time err':>9}")
    for r, e, h in zip(rows, err, held_out):
        print(f"{r['grid']:>5} {r['resolution']:>5} chunk {r['chunk']:>3}  {e[0]:+8.1%} "
              f"{h[0]:+10.1%} {e[1]:+8.1%} {e[2]:+9.1%}")
    within = float(np.mean(np.abs(err[:, 0]) <= 0.3))
    held = held_out[~np.isnan(held_out[:, 0]), 0]
    within_held = float(np.mean(np.abs(held) <= 0.3)) if len(held) else None
    print(f"\npeak RSS within 30%: {within:.0%} of chunks in-sample; largest error "
          f"{np.max(np.abs(err[:, 0])):.1%}")
    if within_held is None:
        print("held out: none (fewer than two configurations: nothing to predict from)")
    else:
        print(f"held out ({len(held)} of {len(rows)} chunks, each configuration predicted from "
              f"the others): {within_held:.0%} within 30%, largest error "
              f"{np.max(np.abs(held)):.1%}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "coefficients": coef,
                       "within_30_percent": within, "within_30_percent_held_out": within_held},
                      fh, indent=1)


if __name__ == "__main__":
    main()
