"""The preview of a mesh and the timeline of a run, from a real run on the example data."""

import json

import numpy as np
import pytest
from conftest import run_mpirecon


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
    image = picture(out)[..., :3]
    # the chunks' bars (done: tab:blue) are drawn, on two rows: one per rank (the left half of
    # the picture: the legend's patch is at the lower right)
    bar = np.all(np.abs(image - [0.12, 0.47, 0.71]) < 0.08, axis=-1)[:, :image.shape[1] // 2]
    assert bar.mean() > 0.005
    rows = np.flatnonzero(bar.any(axis=1))
    assert len(rows) and (np.diff(rows) > 5).sum() == 1  # two bands apart
    chunks = json.load(open(report))["chunks"]
    assert all(c["started"] is not None and c["started"] >= 0 for c in chunks)
    assert {c["rank"] for c in chunks} == {0, 1}


def test_pictures_of_bad_inputs(tmp_path):
    (tmp_path / "r.json").write_text("{}")
    proc = run_mpirecon(["report", str(tmp_path / "r.json"), "--plot",
                         str(tmp_path / "t.png")], timeout=60)
    assert proc.returncode == 2 and "not a readable mpirecon report" in proc.stderr
    proc = run_mpirecon(["preview", str(tmp_path / "none.ply"), "-o", str(tmp_path / "p.png")],
                        timeout=60)
    assert proc.returncode == 2 and "none.ply" in proc.stderr
