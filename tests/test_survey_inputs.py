"""Inputs seen in real surveys (issue 23), on the synthetic survey (about 1 point per m^2,
ground and five buildings; 2x2 grid, depth 7): a wall scanned as columns of points with the
same x-y at many heights, two tiles that overlap, outliers kilometres away in z, a region
1,000 times sparser than the rest, and a tile in feet beside tiles in metres. Each gives a
mesh that says success only with its input covered (or says loudly what it left out), or a
clear refusal, and loses nothing without counting it. (Exact and near duplicates:
test_spacing.py and test_end_to_end.py.)
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np
import pytest
from conftest import run_mpirecon
from synthetic import ground, survey

from mpirecon.errors import InputError
from mpirecon.output.read import read_mesh
from mpirecon.store.ingest import ingest
from mpirecon.store.sources import crs_words

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TILES = sorted(glob.glob(os.path.join(REPO, "examples", "data", "montpellier", "*.laz")))
AUTZEN = os.path.join(REPO, "tests", "data", "autzen_trim.laz")  # Oregon Lambert, in feet

RUN = ["--grid", "2x2", "--depth", "7", "--threads", "1"]


def mesh_of(folder, name, clouds, *options):
    """``clouds`` (one array per input file) ingested and meshed: (mesh, report)."""
    paths = []
    for i, xyz in enumerate(clouds):
        paths.append(str(folder / f"{name}-{i}.npy"))
        np.save(paths[-1], xyz)
    store, mesh, report = (str(folder / f"{name}.{ext}") for ext in ("h5", "ply", "json"))
    ingest(paths, store)
    proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--report", report, *RUN, *options],
                        n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return read_mesh(mesh), json.load(open(report))


def area(mesh) -> float:
    v = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    folder = tmp_path_factory.mktemp("survey")
    xyz = survey()
    return folder, xyz, mesh_of(folder, "clean", [xyz])


@pytest.mark.slow
def test_a_wall_scanned_as_columns_is_meshed(clean):
    folder, xyz, (mesh0, _) = clean
    # a 40 m wall in the open ground north of the buildings, every 0.5 m a column of 30
    # points at the same x-y from the ground to 15 m (a terrestrial or oblique scan)
    columns = np.array([[x, 100.0, z] for x in np.arange(20.0, 60.0, 0.5)
                        for z in np.linspace(0.0, 15.0, 30)])
    mesh, report = mesh_of(folder, "wall", [np.vstack([xyz, columns])])
    assert report["totals"]["points"] == len(xyz) + len(columns)  # nothing lost on the way
    assert report["coverage"]["fraction"] >= 0.98
    v = mesh.vertices
    near = (np.abs(v[:, 1] - 100.0) < 1.0) & (v[:, 0] > 22.0) & (v[:, 0] < 58.0)
    assert v[near, 2].max() > 10.0  # the wall stands up in the mesh (no building is there)
    assert mesh0.vertices[(np.abs(mesh0.vertices[:, 1] - 100.0) < 1.0)
                          & (mesh0.vertices[:, 0] > 22.0)
                          & (mesh0.vertices[:, 0] < 58.0), 2].max() < 3.0
    assert 1.0 < area(mesh) / area(mesh0) < 1.1


@pytest.mark.slow
def test_two_overlapping_tiles_mesh_as_one_cloud(clean):
    folder, xyz, (mesh0, _) = clean
    west, east = xyz[xyz[:, 0] < 90.0], xyz[xyz[:, 0] >= 60.0]  # 30 m in both tiles
    mesh, report = mesh_of(folder, "overlap", [west, east])
    assert report["totals"]["points"] == len(west) + len(east)
    assert report["coverage"]["fraction"] >= 0.98
    assert abs(area(mesh) / area(mesh0) - 1.0) < 0.05


@pytest.mark.slow
def test_outliers_kilometres_away_in_z_are_left_out_and_counted(clean):
    folder, xyz, (mesh0, report0) = clean
    rng = np.random.default_rng(3)  # birds 3 km up, multipath echoes 500 m down
    high = xyz[rng.choice(len(xyz), 20, replace=False)] + [0, 0, 3000.0]
    low = xyz[rng.choice(len(xyz), 5, replace=False)] - [0, 0, 500.0]
    noisy = np.vstack([xyz, high, low])
    mesh, report = mesh_of(folder, "outliers", [noisy])
    assert report["store_summary"]["z_outliers"] == {"below": 5, "above": 20, "left_out": True}
    assert report["totals"]["points"] == len(xyz)  # every other point, and counted
    assert report["resolved"]["cell"] == report0["resolved"]["cell"]  # the lattice unchanged
    np.testing.assert_array_equal(mesh.vertices, mesh0.vertices)
    # kept on request: the lattice then spans 3.5 km and its cells grow with it
    _, kept = mesh_of(folder, "outliers-kept", [noisy], "--keep-z-outliers")
    assert kept["store_summary"]["z_outliers"]["left_out"] is False
    assert kept["totals"]["points"] == len(noisy)
    assert kept["resolved"]["cell"] > 20 * report0["resolved"]["cell"]


@pytest.mark.slow
def test_a_region_a_thousand_times_sparser_is_reported_where_not_meshed(tmp_path):
    # the survey at 10 points per m^2 east of x = 50 m, bare ground at 0.01 west of it
    dense = survey(density=10.0)
    rng = np.random.default_rng(5)
    n = rng.poisson(0.01 * 50 * 110)
    x, y = rng.uniform(0, 50, n), rng.uniform(0, 110, n)
    xyz = np.vstack([dense[dense[:, 0] >= 50.0], np.column_stack([x, y, ground(x, y)])])
    np.save(tmp_path / "sparse.npy", xyz)
    store = str(tmp_path / "sparse.h5")
    ingest([str(tmp_path / "sparse.npy")], store)

    def run(*options):
        report = str(tmp_path / "sparse.json")
        proc = run_mpirecon(["reconstruct", store, "-o", str(tmp_path / "sparse.ply"),
                             "--report", report, "--grid", "2x2", "--threads", "1", *options],
                            n=2)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc, json.load(open(report))

    # at a 0.75 m cell the west is not meshed: the points hide it (99.9% covered), the ground
    # does not, and the warning says where
    proc, report = run("--depth", "7")
    assert report["store_summary"]["z_outliers"] == {"below": 0, "above": 0, "left_out": False}
    assert report["totals"]["points"] == len(xyz)
    assert report["coverage"]["fraction"] > 0.99
    assert report["coverage"]["area_fraction"] < 0.85
    assert "a region much sparser than the rest is not meshed" in proc.stderr
    boxes = [c["uncovered_xy"] for c in report["chunks"] if c["coverage_area"] < 0.85]
    assert boxes and all(box[0] < 50.0 for box in boxes)
    # a cell near the sparse region's spacing (10 m) meshes it, as the warning says
    proc, report = run("--resolution", "6")
    assert report["coverage"]["area_fraction"] > 0.98
    assert "not meshed" not in proc.stderr


def test_a_tile_in_feet_beside_tiles_in_metres_is_refused_by_its_crs(tmp_path):
    # real tiles: Montpellier in Lambert-93 (metres), Autzen in Oregon Lambert (feet)
    store = tmp_path / "mixed.h5"
    with pytest.raises(InputError, match=r"different coordinate systems: .*\(metre\).*"
                                         r"\(foot\)"):
        ingest([TILES[0], TILES[1], AUTZEN], str(store))
    assert os.listdir(tmp_path) == []


def test_a_tile_in_feet_without_a_crs_is_refused_as_far_from_the_others(tmp_path):
    import laspy

    paths = []  # the six Montpellier tiles as bare x y z (no CRS), the third one in feet
    for i, tile in enumerate(TILES):
        las = laspy.read(tile)
        xyz = np.column_stack([las.x, las.y, las.z]) / (0.3048 if i == 2 else 1.0)
        paths.append(str(tmp_path / f"tile{i}.npy"))
        np.save(paths[-1], xyz)
    store = str(tmp_path / "feet.h5")
    with pytest.raises(InputError, match=r"tile2.npy is .* from the nearest other file.*feet "
                                         r"beside metres"):
        ingest(paths, store)
    assert not os.path.exists(store)
    # in metres all six make one store; the command line can insist on the scattered ones
    assert ingest(paths[:2] + paths[3:], store).point_count > 0
    proc = run_mpirecon(["ingest", *paths, "-o", str(tmp_path / "insisted.h5"),
                         "--allow-scattered"])
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_a_coordinate_system_in_a_few_words():
    wkt = ('COMPD_CS["RGF93 v1 / Lambert-93 + NGF-IGN69 height",PROJCS["RGF93 v1 / Lambert-93",'
           'GEOGCS["RGF93 v1",UNIT["degree",0.0174532925199433]],UNIT["metre",1]],'
           'VERT_CS["NGF-IGN69 height",UNIT["metre",1]]]')
    assert crs_words(wkt) == "RGF93 v1 / Lambert-93 + NGF-IGN69 height (metre)"
    assert crs_words('PROJCS["x",UNIT["US survey foot",0.3048006096012192]]') == \
        "x (US survey foot)"
