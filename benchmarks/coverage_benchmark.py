"""Coverage benchmark: how much of its input each mesh covers (the report's coverage), for honest
meshes of real and synthetic data and for runs whose trims removed the surface; the figures
behind --min-coverage (docs/reliability.md).

Cases: the Montpellier block (default solve, Open3D's chunks, ball pivoting, alpha shapes, a
finer cell), the Autzen scan (sparse, feet), the Stanford bunny (a closed object), a synthetic
survey at one point per m^2 without and with issue 18's duplicates (half the points with a
twin 1 cm away, 4% exact copies), and failures made on purpose: the 4 cm support radius that
those duplicates once made of the survey's spacing, a support radius of a tenth of the
Montpellier spacing, and a density trim at the 90% quantile.

    python benchmarks/coverage_benchmark.py [--ranks 2] [--json benchmarks/results/coverage.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "tests"))

from benchlib import example_store, print_table, run_mpirecon, write_json  # noqa: E402

DATA = os.path.join(REPO, "tests", "data")


def stores(work: str) -> dict:
    from synthetic import survey, with_duplicates

    from mpirecon.store.ingest import ingest

    made = {"montpellier": example_store(work)}
    for name, path in (("autzen", os.path.join(DATA, "autzen_trim.laz")),
                       ("bunny", os.path.join(DATA, "bunny.ply"))):
        made[name] = os.path.join(work, f"{name}.h5")
        ingest([path], made[name])
    clean = survey()
    for name, xyz in (("survey", clean),
                      ("survey+duplicates", with_duplicates(with_duplicates(
                          clean, 0.5, "near", seed=3), 0.04, "exact", seed=4))):
        np.save(os.path.join(work, f"{name}.npy"), xyz)
        made[name] = os.path.join(work, f"{name}.h5")
        ingest([os.path.join(work, f"{name}.npy")], made[name])
    return made


CASES = [  # (store, what, arguments)
    ("montpellier", "default 2x2 depth 9", ["--grid", "2x2", "--depth", "9"]),
    ("montpellier", "open3d 2x2 depth 9", ["--grid", "2x2", "--depth", "9",
                                           "--solver", "open3d"]),
    ("montpellier", "default 3x3 0.2 m", ["--grid", "3x3", "--resolution", "0.2"]),
    ("montpellier", "bpa 2x2", ["--grid", "2x2", "--method", "bpa"]),
    ("montpellier", "alpha 2x2", ["--grid", "2x2", "--method", "alpha"]),
    ("autzen", "default 2x2 depth 9", ["--grid", "2x2", "--depth", "9"]),
    ("bunny", "1x1 2 mm tangent", ["--resolution", "0.002", "--orient", "tangent"]),
    ("survey", "default 2x2 depth 7", ["--grid", "2x2", "--depth", "7"]),
    ("survey+duplicates", "default 2x2 depth 7", ["--grid", "2x2", "--depth", "7"]),
    ("survey", "support 0.04 (duplicates, before)", ["--grid", "2x2", "--depth", "7",
                                                     "--support-radius", "0.04"]),
    ("montpellier", "support 0.009 (a tenth)", ["--grid", "2x2", "--depth", "9",
                                                "--support-radius", "0.009"]),
    ("montpellier", "trim quantile 0.9", ["--grid", "2x2", "--depth", "9",
                                          "--trim-quantile", "0.9"]),
]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    work = tempfile.mkdtemp(prefix="mpirecon-coverage-")
    made = stores(work)
    rows = []
    for name, what, extra in CASES:
        out = os.path.join(work, f"{name}-{len(rows)}.ply")
        report = out.replace(".ply", ".json")
        proc = run_mpirecon(args.ranks, "-q", "reconstruct", made[name], "-o", out,
                            "--threads", 1, "--report", report, *extra, capture_output=True,
                            text=True)
        if proc.returncode not in (0, 5):
            sys.exit(f"{name} {what}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
        rep = json.load(open(report))
        rows.append({"store": name, "case": what, "exit": proc.returncode,
                     "coverage": rep["coverage"]["fraction"],
                     "triangles": rep["totals"]["triangles"],
                     "support_radius": rep["resolved"]["support_radius"],
                     "spacing_xy": rep["resolved"]["point_spacing_xy"]})
        print(f"{name}: {what}: coverage {rows[-1]['coverage']}, exit {proc.returncode}",
              flush=True)
    print_table(["store", "case", "exit", "coverage", "triangles", "support", "spacing"],
                [[r["store"][:10], r["case"][:10], r["exit"], f"{r['coverage']:.4f}",
                  r["triangles"], f"{r['support_radius']:.3g}", f"{r['spacing_xy']:.3g}"]
                 for r in rows])
    print()
    print("| store | case | coverage | exit status | triangles | support radius | x-y spacing |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['store']} | {r['case']} | {r['coverage']:.3f} | {r['exit']} | "
              f"{r['triangles']:,} | {r['support_radius']:.3g} | {r['spacing_xy']:.3g} |")
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
