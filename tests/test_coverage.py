"""Issue 18: a survey with duplicates gives the mesh it gives without them, and a run whose mesh
covers far less than its input says so (exit status 5, outputs marked incomplete). Issue 23:
the ground the points stand for is measured too (area probes), so that a much sparser region
left out is reported, not hidden among the points."""

import json

import numpy as np
import pytest
from conftest import run_mpirecon
from synthetic import survey, with_duplicates

from mpirecon.geometry.distance import mesh_to_mesh
from mpirecon.output.read import read_mesh
from mpirecon.store.ingest import ingest
from mpirecon.surface.coverage import (
    area_probes,
    area_sums,
    chunk_coverage,
    chunk_fraction,
    covered_probes,
    probe_points,
    weighted_sums,
)


def test_probes_are_an_even_deterministic_sample():
    xyz = np.arange(30_000, dtype=float).reshape(-1, 3)
    probes = probe_points(xyz, 100)
    assert len(probes) == 100 and np.array_equal(probes, probe_points(xyz, 100))
    assert probes[0, 0] == 0 and probes[-1, 0] == xyz[-1, 0]
    assert len(probe_points(xyz[:10], 100)) == 10


def test_a_probe_is_covered_within_the_radius_of_a_vertex():
    vertices = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    probes = np.array([[0.5, 0, 0], [10, 0.9, 0], [5.0, 0, 0], [0, 0, 3]])
    assert covered_probes(vertices, probes, 1.0) == 2
    assert covered_probes(np.zeros((0, 3)), probes, 1.0) == 0
    assert chunk_coverage(vertices, probes, 0.5) == {"probes": 4, "covered": 2, "radius": 1.5}
    assert chunk_coverage(vertices, None, 0.5) is None


def test_the_run_weighs_each_chunk_by_its_points():
    rows = [{"points": 1000, "status": "done", "coverage_probes": 100, "coverage_covered": 90},
            {"points": 3000, "status": "done", "coverage_probes": 100, "coverage_covered": 10},
            {"points": 500, "status": "empty"},           # no surface: none of it covered
            {"points": 0, "status": "failed"},            # reported on its own
            {"points": 200, "status": "done"}]            # kept by an older version
    assert [chunk_fraction(r) for r in rows] == [0.9, 0.1, 0.0, None, None]
    covered, points = weighted_sums(rows)
    assert points == 4500 and covered == pytest.approx(900 + 300)


def two_densities(seed=0):
    """A 100 x 50 plane: its west half at 10 points per m^2, its east half at 0.01."""
    rng = np.random.default_rng(seed)
    dense = rng.uniform([0, 0], [50, 50], (25_000, 2))
    sparse = rng.uniform([50, 0], [100, 50], (25, 2))
    xy = np.vstack([dense, sparse])
    return np.column_stack([xy, np.zeros(len(xy))])


def test_area_probes_spread_over_the_ground_not_over_the_points():
    xyz = two_densities()
    probes, area = area_probes(xyz, np.ones(len(xyz), dtype=bool))
    assert 0.7 * 5000 < area < 1.3 * 5000
    east = (probes[:, 0] > 50).mean()  # a thousandth of the points, half the ground
    assert 0.3 < east < 0.7
    assert np.array_equal(probes, area_probes(xyz, np.ones(len(xyz), dtype=bool))[0])
    assert (probe_points(xyz)[:, 0] > 50).mean() < 0.01  # what the point probes see
    # the core alone is probed; its overlap only measures the density at its edge
    core = xyz[:, 1] < 25
    probes, half = area_probes(xyz, core)
    assert (probes[:, 1] < 25).all() and half == pytest.approx(area / 2, rel=0.2)
    assert area_probes(xyz, np.zeros(len(xyz), dtype=bool))[1] == 0.0


def test_the_ground_a_mesh_leaves_out_is_measured_and_located():
    xyz = two_densities()
    ground = area_probes(xyz, np.ones(len(xyz), dtype=bool))
    vertices = xyz[xyz[:, 0] < 50]  # a mesh of the dense half only
    got = chunk_coverage(vertices, probe_points(xyz), 1.0, ground)
    assert got["covered"] / got["probes"] > 0.99  # the points say all is well
    assert 0.3 < got["area_covered"] / got["area_probes"] < 0.7
    x0, y0, x1, y1 = got["uncovered_xy"]
    assert x0 > 50 and x1 <= 100
    assert chunk_coverage(xyz, probe_points(xyz), 1.0, ground)["uncovered_xy"] is None
    rows = [{"points": 10, "status": "done", "input_area": 300.0, "coverage_area": 0.5},
            {"points": 10, "status": "empty", "input_area": 100.0},  # none of it covered
            {"points": 10, "status": "done"}]                       # not measured
    assert area_sums(rows) == (150.0, 400.0)


CELL = 0.64   # the synthetic survey at --depth 7 on a 2x2 grid: the finest cell (metres)


@pytest.fixture(scope="module")
def surveys(tmp_path_factory):
    """Stores of the synthetic survey (about 1 point per m^2) without and with duplicates."""
    out = tmp_path_factory.mktemp("surveys")
    clean = survey()
    clouds = {"clean": clean,
              # issue 18's survey: half its points have a twin 1 cm away, 4% are exact copies
              "issue": with_duplicates(with_duplicates(clean, 0.5, "near", seed=3), 0.04,
                                       "exact", seed=4)}
    for kind in ("exact", "near", "z"):
        for share in (0.05, 0.5):
            clouds[f"{kind}{int(100 * share)}"] = with_duplicates(clean, share, kind)
    stores = {}
    for name, xyz in clouds.items():
        np.save(out / f"{name}.npy", xyz)
        ingest([str(out / f"{name}.npy")], str(out / f"{name}.h5"))
        stores[name] = str(out / f"{name}.h5")
    return out, stores


_MADE: dict = {}


def _mesh(surveys, name, *extra):
    """The survey ``name`` meshed on a 2x2 grid at depth 7 (once per arguments)."""
    out, stores = surveys
    key = (name, *extra)
    if key not in _MADE:
        stem = out / "-".join(k.strip("-") for k in key)
        mesh, report = f"{stem}.ply", f"{stem}.json"
        proc = run_mpirecon(["reconstruct", stores[name], "-o", mesh, "--grid", "2x2",
                             "--depth", "7", "--threads", "1", "--report", report, *extra])
        _MADE[key] = (proc, mesh, report)
    return _MADE[key]


def _area(mesh):
    v = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()


# Within these a survey with duplicates meshes "the same" as the clean one, per kind of
# duplicate: relative change of area and triangles, mesh-to-mesh distance (both ways) mean and
# 95th percentile in cells (0.64 m), loss of coverage. Measured on 2026-12-24, the largest of
# both ways (area, triangles, mean, p95, coverage lost):
#   exact5 0.3%, 0.2%, 0.014, 0.016, 0.0002   exact50 0.05%, 0.5%, 0.026, 0.053, 0
#   z5     0.2%, 0.2%, 0.047, 0.188, 0.0001   z50     0.3%, 0.8%, 0.065, 0.310, 0
#   near5  0.3%, 0.4%, 0.080, 0.469, 0        near50  2.2%, 1.6%, 0.144, 1.069, 0
#   issue  0.3%, 0.02%, 0.116, 0.793, 0 (distributed); 0.8%, 0.3%, 0.115, 0.531, 0 (open3d)
# Each bound is its kind's worst with a margin for another machine's floating point.
SAME = {"exact": {"area": 0.01, "triangles": 0.01, "mean_cells": 0.04, "p95_cells": 0.08,
                  "coverage": 0.002},
        "z": {"area": 0.01, "triangles": 0.015, "mean_cells": 0.09, "p95_cells": 0.42,
              "coverage": 0.002},
        "near": {"area": 0.03, "triangles": 0.025, "mean_cells": 0.19, "p95_cells": 1.35,
                 "coverage": 0.003},
        "issue": {"area": 0.012, "triangles": 0.006, "mean_cells": 0.15, "p95_cells": 1.0,
                  "coverage": 0.002}}


@pytest.mark.slow
@pytest.mark.parametrize("name,solver", [("exact5", "auto"), ("near5", "auto"), ("z5", "auto"),
                                         ("exact50", "auto"), ("near50", "auto"),
                                         ("z50", "auto"), ("issue", "auto"),
                                         ("issue", "open3d")])
def test_duplicates_leave_the_mesh_as_it_is(surveys, name, solver):
    proc, mesh, report = _mesh(surveys, "clean", "--solver", solver)
    assert proc.returncode == 0, proc.stderr[-2000:]
    clean, clean_report = read_mesh(str(mesh)), json.load(open(report))
    proc, mesh, report = _mesh(surveys, name, "--solver", solver)
    assert proc.returncode == 0, proc.stderr[-2000:]
    dirty, dirty_report = read_mesh(str(mesh)), json.load(open(report))
    same = SAME[name.rstrip("0123456789")]
    assert abs(_area(dirty) / _area(clean) - 1) < same["area"]
    assert abs(dirty.n_triangles / clean.n_triangles - 1) < same["triangles"]
    for a, b in ((dirty, clean), (clean, dirty)):
        d = mesh_to_mesh(a, b)
        assert d.mean() < same["mean_cells"] * CELL and np.quantile(d, 0.95) < \
            same["p95_cells"] * CELL, (d.mean() / CELL, np.quantile(d, 0.95) / CELL)
    assert dirty_report["coverage"]["fraction"] > clean_report["coverage"]["fraction"] - \
        same["coverage"]
    # the support radius and the spacing did not shrink with the duplicates
    assert dirty_report["resolved"]["support_radius"] == pytest.approx(
        clean_report["resolved"]["support_radius"], rel=0.03)
    merged = sum(c["duplicates_merged"] for c in dirty_report["chunks"])
    extra = dirty_report["store_summary"]["points"] - clean_report["store_summary"]["points"]
    assert merged >= 0.95 * extra


@pytest.mark.slow
def test_a_mesh_that_covers_nearly_nothing_fails_loudly(surveys):
    # the support radius that duplicates once made of this survey's spacing (4 cm): the trim
    # removes nearly the whole surface
    proc, mesh, report = _mesh(surveys, "clean", "--support-radius", "0.04")
    assert proc.returncode == 5, proc.stderr[-2000:]
    assert "covers only" in proc.stderr and "--min-coverage 0" in proc.stderr
    figures = json.load(open(report))
    assert figures["coverage"]["too_low"] and figures["coverage"]["fraction"] < 0.05
    with open(mesh, "rb") as fh:
        assert b"comment mpirecon INCOMPLETE: the mesh covers" in fh.read(2000)
    # what the user says is expected is not an error
    proc, mesh, report = _mesh(surveys, "clean", "--support-radius", "0.04",
                               "--min-coverage", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(mesh, "rb") as fh:
        assert b"INCOMPLETE" not in fh.read(2000)


@pytest.mark.slow
def test_an_hdf5_mesh_that_covers_too_little_says_so(surveys):
    import h5py

    out, stores = surveys
    mesh = out / "low.h5"
    proc = run_mpirecon(["reconstruct", stores["clean"], "-o", str(mesh), "--grid", "2x2",
                         "--depth", "7", "--support-radius", "0.04", "--solver", "open3d"],
                        n=2)
    assert proc.returncode == 5, proc.stderr[-2000:]
    with h5py.File(mesh) as f:
        assert bool(f.attrs["coverage_too_low"]) and f.attrs["coverage"] < 0.05
