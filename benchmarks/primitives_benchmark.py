"""The pieces of work around the solve that were made faster on 2026-12-21, each against the
way it was done before, side by side in one run (alternating, best of --repeats):

- the store's spacing sample (rank 0, before any rank starts: every rank waits for it) with
  numpy's plain np.unique, which numpy 2.3+ answers with a hash table, against
  geometry/arrays.count_distinct (one sort), on the example block and on Autzen;
- vertex normals (every chunk's cut, every finished mesh) with np.add.at against
  geometry/arrays.sums_by_index (np.bincount), on a terrain mesh of about 2 M triangles;
- a mesh's coverage of its probes (every chunk) with two balanced trees of its vertices, as
  before, against surface/coverage.chunk_coverage (one unbalanced tree);
- PROJ's identification of Autzen's coordinate system (no EPSG code: PROJ searches its
  database), which every rank paid when it wrote the mesh header; ingest now records the code.

Each row also says whether both ways gave the same answer (the same bits). Not part of the test
suite; about a minute on 2 cores.

    python benchmarks/primitives_benchmark.py [--repeats 5] [--json benchmarks/results/primitives.json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np
from benchlib import (AUTZEN_TILES, EXAMPLE_TILES, REPO, mpi_env, print_table, side_by_side,
                      write_json)

sys.path.insert(0, REPO)

from mpirecon.geometry import spacing  # noqa: E402
from mpirecon.geometry.arrays import count_distinct  # noqa: E402
from mpirecon.geometry.mesh import vertex_normals  # noqa: E402
from mpirecon.store.format import read_meta  # noqa: E402
from mpirecon.store.reader import sample_spacing  # noqa: E402
from mpirecon.surface.coverage import COVERAGE_CELLS, chunk_coverage  # noqa: E402

BLOCKS = (("example block", EXAMPLE_TILES), ("Autzen", AUTZEN_TILES))


def row(what: str, got: dict, same: bool) -> dict:
    before, after = got["seconds"]["before"], got["seconds"]["after"]
    return {"what": what, "before_s": round(before, 4), "after_s": round(after, 4),
            "ratio": round(after / before, 3), "same_result": bool(same)}


def ingested(folder: str) -> dict[str, str]:
    """Each of BLOCKS ingested once into ``folder``: name -> store."""
    stores = {}
    for name, tiles in BLOCKS:
        stores[name] = os.path.join(folder, f"{name.split()[0]}.h5")
        subprocess.run([sys.executable, "-m", "mpirecon", "ingest", *tiles, "-o", stores[name],
                        "-q"], env=mpi_env(), check=True)
    return stores


def spacing_rows(stores: dict[str, str], repeats: int) -> list[dict]:
    rows = []
    for name, store in stores.items():
        meta = read_meta(store)

        def measured(count, meta=meta):
            def run():
                spacing.count_distinct = count
                try:
                    return sample_spacing(meta)
                finally:
                    spacing.count_distinct = count_distinct
            return run

        got = side_by_side({"before": measured(lambda a: len(np.unique(a))),
                            "after": measured(count_distinct)}, repeats)
        rows.append(row(f"spacing sample, {name}", got,
                        got["results"]["before"] == got["results"]["after"]))
    return rows


def terrain(n: int = 1000, seed: int = 3):
    """A jittered height field of n x n vertices, 2 (n-1)^2 triangles, in metres far from the
    origin (as a survey's)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * 0.25, np.arange(n) * 0.25)
    z = 20 + np.sin(x / 7) * np.cos(y / 5) + rng.normal(0, 0.02, x.shape)
    vertices = np.column_stack([x.ravel() + 770000, y.ravel() + 6277000, z.ravel()])
    i = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    triangles = np.concatenate([np.column_stack([i, i + 1, i + n]),
                                np.column_stack([i + 1, i + n + 1, i + n])])
    return vertices, triangles


def normals_before(vertices, triangles):
    """vertex_normals as it was: np.add.at per corner."""
    normals = np.zeros((len(vertices), 3))
    p = vertices[triangles]
    face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    for k in range(3):
        np.add.at(normals, triangles[:, k], face)
    length = np.linalg.norm(normals, axis=1)
    flat = length == 0
    normals[flat] = (0.0, 0.0, 1.0)
    length[flat] = 1.0
    return (normals / length[:, None]).astype(np.float32)


def coverage_before(vertices, probes, cell, ground):
    """chunk_coverage's distances as they were: a balanced tree per kind of probe."""
    from scipy.spatial import cKDTree

    radius = COVERAGE_CELLS * cell
    dist, _ = cKDTree(vertices).query(probes, k=1, distance_upper_bound=radius)
    covered = int(np.count_nonzero(dist <= radius))
    dist, _ = cKDTree(vertices).query(ground[0], k=1, distance_upper_bound=radius)
    return covered, int(np.count_nonzero(dist <= radius))


def mesh_rows(repeats: int) -> list[dict]:
    vertices, triangles = terrain()
    got = side_by_side({"before": lambda: normals_before(vertices, triangles),
                        "after": lambda: vertex_normals(vertices, triangles)}, repeats)
    rows = [row(f"vertex normals, {len(triangles):,} triangles", got,
                np.array_equal(got["results"]["before"], got["results"]["after"]))]
    rng = np.random.default_rng(4)
    probes = vertices[rng.integers(0, len(vertices), 4096)] + rng.normal(0, 0.3, (4096, 3))
    ground = (vertices[rng.integers(0, len(vertices), 4096)] + rng.normal(0, 0.3, (4096, 3)),
              1.0)
    got = side_by_side({"before": lambda: coverage_before(vertices, probes, 0.25, ground),
                        "after": lambda: chunk_coverage(vertices, probes, 0.25, ground)},
                       repeats)
    after = got["results"]["after"]
    rows.append(row(f"coverage of 2 x 4,096 probes, {len(vertices):,} vertices", got,
                    got["results"]["before"] == (after["covered"], after["area_covered"])))
    return rows


def epsg_row(store: str, repeats: int) -> dict:
    """The first identification in a fresh process (pyproj imported and the text parsed
    first, as a run has them by then): what every rank paid before ingest kept the code;
    and whether the code kept is the one PROJ finds."""
    code = ("import sys, time; sys.path.insert(0, sys.argv[1]);"
            "from mpirecon.store.format import read_meta;"
            "from mpirecon.store.crs import _parsed, epsg_of, store_epsg;"
            "m = read_meta(sys.argv[2]); _parsed(m.crs); t = time.perf_counter();"
            "found = epsg_of(m.crs); a = time.perf_counter() - t; t = time.perf_counter();"
            "kept = store_epsg(m); print(a, time.perf_counter() - t, found == kept)")
    runs = [subprocess.run([sys.executable, "-c", code, REPO, store], capture_output=True,
                           text=True, check=True).stdout.split() for _ in range(repeats)]
    before, after = min(float(r[0]) for r in runs), min(float(r[1]) for r in runs)
    return {"what": "EPSG code of Autzen's system, at the write", "before_s": round(before, 4),
            "after_s": round(after, 4), "ratio": round(after / before, 4),
            "same_result": all(r[2] == "True" for r in runs)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mpirecon-primitives-") as folder:
        stores = ingested(folder)
        rows = spacing_rows(stores, args.repeats)
        rows += mesh_rows(args.repeats)
        rows.append(epsg_row(stores["Autzen"], args.repeats))
    write_json(args.json, rows)
    print_table(["what", "before s", "after s", "after / before", "same result"],
                [[r["what"], r["before_s"], r["after_s"], r["ratio"],
                  "yes" if r["same_result"] else "NO"]
                 for r in rows])


if __name__ == "__main__":
    main()
