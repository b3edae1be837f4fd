"""The preview of a mesh and the timeline of a run, from a real run on the example data."""

import json

import numpy as np
import pytest
from conftest import run_mpirecon
from test_distance import terrain

from mpirecon.output.pictures import cluster_vertices


@pytest.fixture(scope="module")
def run(montpellier_store, tmp_path_factory):
    folder = tmp_path_factory.mktemp("pictures")
    mesh, report = str(folder / "m.ply"), str(folder / "r.json")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--grid", "3x3",
                         "--depth", "7", "--threads", "1", "--report", report, "-q"], n=2,
                        timeout=200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return folder, mesh, report


def picture(path):
    from matplotlib.image import imread

    image = imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 300
    return image


@pytest.mark.slow
def test_preview_shades_the_mesh_and_decimates_big_ones(run):
    folder, mesh, _ = run
    out = str(folder / "preview.png")
    proc = run_mpirecon(["preview", mesh, "-o", out, "--max-triangles", "20000"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    shown, total = (int(w) for w in proc.stdout.split(": ")[1].split()[0:3:2])
    assert shown <= 20000 < total
    image = picture(out)[..., :3]
    background = np.all(image > 0.99, axis=-1).mean()
    assert 0.05 < background < 0.9  # the mesh covers part of the frame
    assert image[~np.all(image > 0.99, axis=-1)].std() > 0.03  # shaded, not flat


@pytest.mark.slow
def test_report_prints_the_run_and_draws_the_timeline(run):
    folder, _, report = run
    out = str(folder / "timeline.png")
    proc = run_mpirecon(["report", report, "--plot", out], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "9 chunks (9 done" in proc.stdout and "rank 1:" in proc.stdout
    assert "    solve: " in proc.stdout and "solver: surface extraction: " in proc.stdout
    got = json.load(open(report))
    rows = got["timeline"]
    # every rank's stages, and the distributed solver's phases on the ranks whose client
    # solved slabs (one slab here: rank 0's), in the run's time
    clients = got["resolved"]["distributed_solve"]["slabs_per_rank"]
    for rank in (0, 1):
        mine = {r["stage"] for r in rows if r["rank"] == rank}
        assert {"inputs and plan", "read points, normals", "solve", "cut surfaces",
                "trim and clip", "write mesh"} <= mine
        phases = {"solver: system (FEM constraints)", "solver: linear solve",
                  "solver: surface extraction"}
        assert phases <= mine if clients[rank] else not phases & mine
    assert all(0 <= r["start"] <= r["end"] <= got["totals"]["seconds"] + 1 for r in rows)
    solve = {r["rank"]: r for r in rows if r["stage"] == "solve"}
    phases = [r for r in rows if r["stage"].startswith("solver: ")]
    assert all(solve[r["rank"]]["start"] <= r["start"] for r in phases)
    # the solve's bars (its colour: the stage's place among the stages) on two rows apart
    from matplotlib import colormaps

    stages = list(dict.fromkeys(r["stage"] for r in rows))
    colour = colormaps["tab20"].colors[stages.index("solve") % 20]
    image = picture(out)[..., :3]
    bar = np.all(np.abs(image - colour) < 0.04, axis=-1)[:, :int(image.shape[1] * 0.75)]
    assert bar.mean() > 0.01
    band = np.flatnonzero(bar.any(axis=1))
    assert len(band) and (np.diff(band) > 5).sum() == 1  # two bands apart
    chunks = got["chunks"]
    assert all(c["started"] is not None and c["started"] >= 0 for c in chunks)
    assert {c["rank"] for c in chunks} == {0, 1}


def test_the_chunk_timeline_of_a_report_without_stages(run, tmp_path):
    _, _, report = run
    got = json.load(open(report))
    del got["timeline"]  # a report from before the stages were timed: its chunks drawn
    old = tmp_path / "old.json"
    old.write_text(json.dumps(got))
    out = str(tmp_path / "chunks.png")
    proc = run_mpirecon(["report", str(old), "--plot", out], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    image = picture(out)[..., :3]
    bar = np.all(np.abs(image - [0.12, 0.47, 0.71]) < 0.08, axis=-1)[:, :image.shape[1] // 2]
    assert bar.mean() > 0.005  # the chunks' bars (done: tab:blue)


def test_pictures_of_bad_inputs(tmp_path):
    (tmp_path / "r.json").write_text("{}")
    proc = run_mpirecon(["report", str(tmp_path / "r.json"), "--plot",
                         str(tmp_path / "t.png")], timeout=60)
    assert proc.returncode == 2 and "not a readable mpirecon report" in proc.stderr
    proc = run_mpirecon(["preview", str(tmp_path / "none.ply"), "-o", str(tmp_path / "p.png")],
                        timeout=60)
    assert proc.returncode == 2 and "none.ply" in proc.stderr


def test_clustering_makes_each_voxel_one_vertex_and_keeps_no_collapsed_triangle():
    mesh = terrain(n=40)
    local = mesh.vertices - mesh.vertices.min(axis=0)
    colors = np.tile(np.array([[10, 20, 30]], dtype=np.uint8), (mesh.n_vertices, 1))
    vertices, triangles, new_colors = cluster_vertices(local, mesh.triangles, colors, 1.0)
    # a 20 m square at 0.5 m: 2 x 2 cells per voxel of 1 m, up to height's extra layers
    assert 400 <= len(vertices) < 3 * 441
    assert (triangles[:, 0] != triangles[:, 1]).all() and (triangles[:, 1] != triangles[:, 2]) \
        .all() and (triangles[:, 0] != triangles[:, 2]).all()
    assert len(np.unique(np.sort(triangles, axis=1), axis=0)) == len(triangles)
    assert 0.2 * mesh.n_triangles / 4 < len(triangles) < mesh.n_triangles / 2
    assert np.allclose(new_colors, [10, 20, 30])
    # every vertex is the mean of its voxel's: inside the voxel
    cell = np.floor(local / 1.0)
    assert np.all(vertices >= cell.min(axis=0)) and np.all(vertices <= local.max(axis=0))
