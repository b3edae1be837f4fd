"""Inputs seen in real surveys (issue 23), on the synthetic survey (about 1 point per m^2,
ground and five buildings; 2x2 grid, depth 7): a wall scanned as columns of points with the
same x-y at many heights, and two tiles that overlap. Each gives a mesh, says success only
with its input covered, and loses nothing.

Found broken and not tested here (docs/limitations.md): outliers kilometres away in z coarsen
the cell silently, and a region 1,000 times sparser than the rest is left out without a word.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_mpirecon
from synthetic import survey

from mpirecon.output.read import read_mesh
from mpirecon.store.ingest import ingest

RUN = ["--grid", "2x2", "--depth", "7", "--threads", "1"]


def mesh_of(folder, name, clouds):
    """``clouds`` (one array per input file) ingested and meshed: (exit, mesh, report)."""
    paths = []
    for i, xyz in enumerate(clouds):
        paths.append(str(folder / f"{name}-{i}.npy"))
        np.save(paths[-1], xyz)
    store, mesh, report = (str(folder / f"{name}.{ext}") for ext in ("h5", "ply", "json"))
    ingest(paths, store)
    proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--report", report, *RUN], n=2)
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
