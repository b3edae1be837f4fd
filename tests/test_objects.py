"""A closed object, not a 2.5-D scene: the Stanford bunny (tests/data/bunny.ply) with normals
oriented by consistent tangent planes, meshed as one chunk and as chunks, under mpirun -n 2."""

import json
import os

import numpy as np
import pytest
from conftest import REPO, run_mpirecon

from mpirecon.geometry.distance import point_to_mesh_distances
from mpirecon.output.read import read_mesh
from mpirecon.store.inputs import read_points

BUNNY = os.path.join(REPO, "tests", "data", "bunny.ply")


@pytest.fixture(scope="module")
def bunny(tmp_path_factory):
    out = tmp_path_factory.mktemp("bunny")
    store = str(out / "bunny.h5")
    proc = run_mpirecon(["ingest", BUNNY, "-o", store])
    assert proc.returncode == 0, proc.stderr
    meshes = {}
    for grid in ("1x1", "2x2"):
        mesh, report = str(out / f"{grid}.ply"), str(out / f"{grid}.json")
        proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--grid", grid,
                             "--resolution", "0.002", "--orient", "tangent", "--overlap", "0.2",
                             "--threads", "1", "--report", report], n=2)
        assert proc.returncode == 0, proc.stderr[-3000:]
        meshes[grid] = (read_mesh(mesh), json.load(open(report)))
    return read_points(BUNNY).xyz, meshes


@pytest.mark.slow
@pytest.mark.parametrize("grid", ["1x1", "2x2"])
def test_bunny_surface_follows_the_scan(bunny, grid):
    points, meshes = bunny
    mesh, report = meshes[grid]
    d = point_to_mesh_distances(mesh, points)
    # the bunny is 0.15 m tall; the cell is 2 mm
    assert np.mean(d) < 0.001 and np.quantile(d, 0.95) < 0.003, (np.mean(d), np.quantile(d, .95))
    # normals point outwards: away from the centre for most of the surface
    centre = points.mean(axis=0)
    outward = ((mesh.vertices - centre) * mesh.normals).sum(axis=1) > 0
    assert outward.mean() > 0.8
    assert report["quality"]["components"] <= 5


@pytest.mark.slow
def test_bunny_in_chunks_matches_one_chunk(bunny):
    _, meshes = bunny
    one, four = meshes["1x1"][0], meshes["2x2"][0]
    d = point_to_mesh_distances(one, four.vertices[::5])
    assert np.mean(d) < 0.001 and np.quantile(d, 0.95) < 0.004
    # chunked along x-y through a closed object: one solve cut into four, the vertices the
    # chunks share made one again, no strip needed, and no edge opened by the cuts
    report = meshes["2x2"][1]
    q, single = report["quality"], meshes["1x1"][1]["quality"]
    assert report["resolved"]["solver"]["used"] == "distributed"
    assert q["welded_vertices"] > 0 and q["strip_triangles"] == 0
    assert q["open_edges"] <= single["open_edges"] * 1.1 + 10
