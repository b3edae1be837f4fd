"""Parameter study of the three surface methods, on the Montpellier block and on the bunny.

Sweeps Poisson depth (time, triangles, peak memory) and samples per node (time, triangles),
ball-pivoting radius, clustering radius and angle threshold (time, faces, holes), and alpha
(time, faces); every configuration runs in a fresh process so that its peak memory is its own.
Prints a table, writes JSON and (with matplotlib: ``pip install -e .[bench]``) a PNG, and
checks each sweep against the trend the papers report, saying where this code disagrees.

    python benchmarks/parameter_study.py [--datasets montpellier,bunny] [--quick] [--out DIR]

One process on the whole cloud, no MPI: the study is about the methods, not the chunking.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

BUNNY = os.path.join(REPO, "tests", "data", "bunny.ply")

# (method, parameter, values); radii, clustering and alpha in point spacings or percent
SWEEPS = {
    "full": [("poisson", "depth", [6, 7, 8, 9, 10, 11]),
             ("poisson", "samples_per_node", [1, 2, 4, 6, 8, 10]),
             ("bpa", "radius", [1.0, 1.5, 2.0, 3.0, 4.0, 6.0]),
             ("bpa", "clustering", [0, 10, 25, 50, 75]),
             ("bpa", "angle_threshold", [180, 90, 60, 45, 30, 15]),
             ("alpha", "alpha", [1.5, 2.0, 3.0, 4.0, 6.0])],
    "quick": [("poisson", "depth", [6, 7, 8]),
              ("poisson", "samples_per_node", [1, 4, 10]),
              ("bpa", "radius", [1.5, 3.0, 6.0]),
              ("bpa", "clustering", [0, 50]),
              ("bpa", "angle_threshold", [180, 30]),
              ("alpha", "alpha", [2.0, 4.0])],
}
BPA_RADIUS = 2.0      # spacings: the ball radius while clustering and angle are swept
POISSON_DEPTH = 9     # while samples per node are swept (the bunny: 7)


def load(dataset: str, cache: str):
    """Points, oriented normals and median spacing, cached as .npz for the child processes."""
    path = os.path.join(cache, f"{dataset}.npz")
    if os.path.exists(path):
        d = np.load(path)
        return d["xyz"], d["normals"], float(d["spacing"])
    from mpirecon.geometry.spacing import cloud_spacing
    from mpirecon.store.inputs import read_points
    from mpirecon.surface.normals import (
        estimate_normals,
        orient_consistent_tangent_planes,
        orient_towards_direction,
    )

    if dataset == "montpellier":
        tiles = os.path.join(REPO, "examples", "data", "montpellier")
        clouds = [read_points(os.path.join(tiles, f)) for f in sorted(os.listdir(tiles))
                  if f.endswith(".laz")]
        xyz = np.concatenate([c.xyz for c in clouds])
        normals = orient_towards_direction(estimate_normals(xyz, 16))
    else:
        xyz = read_points(BUNNY).xyz
        normals = orient_consistent_tangent_planes(xyz, estimate_normals(xyz, 16), 16)
    spacing = cloud_spacing(xyz, dims=3)
    np.savez(path, xyz=xyz, normals=normals, spacing=spacing)
    return xyz, normals, spacing


def holes(triangles: np.ndarray) -> int:
    """Boundary loops (and open boundary chains) of a mesh: its holes, the outer border too."""
    from mpirecon.geometry.topology import chains_from_edges, directed_boundary_edges

    return len(chains_from_edges(directed_boundary_edges(triangles)))


def run_one(spec: dict) -> dict:
    """In a child process: one method with one parameter value; time and peak memory."""
    import open3d  # noqa: F401 - imported before the baseline: its own memory is not the method's

    from mpirecon.surface.methods import alpha_shape, ball_pivoting, poisson

    xyz, normals, spacing = load(spec["dataset"], spec["cache"])
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    method, param, value = spec["method"], spec["param"], spec["value"]
    t0 = time.perf_counter()
    if method == "poisson":
        depth = value if param == "depth" else spec["depth"]
        spn = value if param == "samples_per_node" else 1.5
        surface = poisson(xyz, normals, None, depth=int(depth), samples_per_node=float(spn))
    elif method == "bpa":
        radius = (value if param == "radius" else BPA_RADIUS) * spacing
        surface = ball_pivoting(
            xyz, normals, None, [radius],
            clustering=float(value) if param == "clustering" else 0.0,
            angle_threshold=float(value) if param == "angle_threshold" and value < 180
            else None)
    else:
        surface = alpha_shape(xyz, None, value * spacing)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {**{k: spec[k] for k in ("dataset", "method", "param", "value")},
            "points": int(len(xyz)), "spacing": spacing, "seconds": round(seconds, 3),
            "triangles": int(surface.n_triangles), "holes": holes(surface.triangles),
            # the process's peak, and what the method added above the loaded process (0 when
            # it fitted in memory the process had already touched)
            "peak_rss_mb": round(peak / 2**20, 1), "method_rss_mb": round((peak - base) / 2**20, 1)}


def trend_checks(rows: list[dict]) -> list[dict]:
    """Each sweep against the papers' trend: agrees or disagrees, with the measured figures."""
    checks = []

    def series(dataset, method, param, key):
        sel = [r for r in rows if (r["dataset"], r["method"], r["param"]) ==
               (dataset, method, param)]
        sel.sort(key=lambda r: r["value"])
        return [r["value"] for r in sel], np.array([r[key] for r in sel], dtype=float)

    for dataset in sorted({r["dataset"] for r in rows}):
        depths, tris = series(dataset, "poisson", "depth", "triangles")
        if len(depths) >= 3:
            # levels whose triangles still grow at least 2x: deeper ones add no detail, the
            # octree stops where a node holds fewer than samples-per-node points
            grows = np.diff(np.log(np.maximum(tris, 1))) >= np.log(2.0)
            last = int(np.argmin(grows)) if not grows.all() else len(grows)
            for key in ("seconds", "triangles", "method_rss_mb"):
                _, y = series(dataset, "poisson", "depth", key)
                ratios = np.exp(np.diff(np.log(np.maximum(y, 1e-3))))
                head = ratios[:last]
                if key == "method_rss_mb":  # below ~10 MB the peak hides in memory touched
                    head = head[y[:last] >= 10]  # while loading: no ratio there
                median = float(np.median(head)) if len(head) else float("nan")
                note = (f"{median:.2f}x up to depth {depths[last]}" if len(head)
                        else "no level grows 2x" if not last else "not measurable")
                if last < len(ratios):
                    note += f", then {', '.join(f'{r:.2f}x' for r in ratios[last:])} (saturated)"
                checks.append({"dataset": dataset, "sweep": f"poisson depth: {key}",
                               "paper": "about 4x per level", "measured": note,
                               "agrees": bool(len(head) and 2.5 <= median <= 6.0)})
        for method, param, key, paper, falls_with_value in (
                ("poisson", "samples_per_node", "seconds", "time falls as it grows", True),
                ("bpa", "radius", "triangles", "faces fall as it grows", True),
                ("bpa", "radius", "holes", "holes grow as it grows", False),
                ("bpa", "clustering", "triangles", "faces fall as it grows", True),
                ("bpa", "clustering", "holes", "holes grow as it grows", False),
                ("bpa", "angle_threshold", "triangles", "faces fall as it shrinks", False),
                ("bpa", "angle_threshold", "holes", "holes grow as it shrinks", True)):
            x, y = series(dataset, method, param, key)
            if len(x) < 2:
                continue
            # from the first value of the sweep to the last; the same at both ends is no trend
            direction = "falls" if y[-1] < y[0] else "grows" if y[-1] > y[0] else "flat"
            measured = " -> ".join(f"{v:g}" for v in y)
            checks.append({"dataset": dataset, "sweep": f"{method} {param}: {key}",
                           "paper": paper,
                           "measured": f"{measured} (at {x[0]:g} .. {x[-1]:g}: {direction})",
                           "agrees": direction == ("falls" if falls_with_value else "grows")})
    return checks


def plot(rows, path) -> bool:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    panels = [("poisson", "depth", "seconds"), ("poisson", "depth", "triangles"),
              ("poisson", "depth", "method_rss_mb"), ("poisson", "samples_per_node", "seconds"),
              ("bpa", "radius", "triangles"), ("bpa", "radius", "holes"),
              ("bpa", "clustering", "triangles"), ("bpa", "angle_threshold", "holes"),
              ("alpha", "alpha", "triangles")]
    fig, axes = plt.subplots(3, 3, figsize=(13, 11))
    for ax, (method, param, key) in zip(axes.ravel(), panels):
        for dataset in sorted({r["dataset"] for r in rows}):
            sel = sorted((r for r in rows if (r["dataset"], r["method"], r["param"]) ==
                          (dataset, method, param)), key=lambda r: r["value"])
            if sel:
                ax.plot([r["value"] for r in sel], [max(r[key], 1e-3) for r in sel], "o-",
                        label=dataset)
        ax.set_yscale("log")
        ax.set_title(f"{method}: {key} vs {param}", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return True


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--datasets", default="montpellier,bunny")
    p.add_argument("--quick", action="store_true", help="a few values per sweep")
    p.add_argument("--out", default=os.path.join(REPO, "out", "parameter-study"))
    p.add_argument("--from-json", default=None,
                   help="redo the trends and the plot from an earlier run's JSON")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # child process
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(json.loads(args.one))))
        return None
    if args.from_json:
        rows = json.load(open(args.from_json))["rows"]
        return report(rows, args.out)
    os.makedirs(args.out, exist_ok=True)
    cache = tempfile.mkdtemp(prefix="mpirecon-study-")
    rows = []
    for dataset in args.datasets.split(","):
        load(dataset, cache)
        for method, param, values in SWEEPS["quick" if args.quick else "full"]:
            for value in values:
                spec = {"dataset": dataset, "method": method, "param": param, "value": value,
                        "cache": cache, "depth": 7 if dataset == "bunny" else POISSON_DEPTH}
                if dataset == "bunny" and method == "poisson" and param == "depth" and value > 10:
                    continue  # 8,171 points: deeper levels only add empty octree
                proc = subprocess.run([sys.executable, __file__, "--one", json.dumps(spec)],
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    row = {**spec, "error": proc.stderr.strip().splitlines()[-1:]}
                else:
                    row = json.loads(proc.stdout.strip().splitlines()[-1])
                rows.append(row)
                print(f"{dataset:>11} {method:>7} {param:>16} {value:>6} "
                      + (f"{row['seconds']:>8.2f} s {row['triangles']:>9} tris "
                         f"{row['holes']:>6} holes {row['method_rss_mb']:>8.1f} MB"
                         if "error" not in row else f"failed: {row['error']}"), flush=True)
    return report(rows, args.out)


def report(rows, out):
    ok = [r for r in rows if "error" not in r]
    checks = trend_checks(ok)
    print("\ntrends (the papers' against this code):")
    for c in checks:
        print(f"{c['dataset']:>11}  {c['sweep']:<34} {'agrees   ' if c['agrees'] else 'DISAGREES'}"
              f"  paper: {c['paper']}; measured: {c['measured']}")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "parameter_study.json"), "w") as fh:
        json.dump({"rows": rows, "trends": checks}, fh, indent=2)
    png = os.path.join(out, "parameter_study.png")
    print(f"\nwrote {out}/parameter_study.json"
          + (f" and {png}" if plot(ok, png) else " (no plot: pip install -e .[bench])"))
    return rows, checks


if __name__ == "__main__":
    main()
