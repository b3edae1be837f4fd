"""The whole job on the Montpellier tiles, under mpirun -n 2 and -n 1, asserted on the mesh."""

import json
import os

import pytest

from conftest import run_mpirecon
from mpirecon.grid import Box
from mpirecon.mesh import read_mesh
from mpirecon.quality import evaluate
from mpirecon.store import StoreReader, read_meta

GRID, DEPTH = "2x2", "9"
# Tile 77050_627755 holds no point beyond this x (a real gap in the block, see PROVENANCE.md)
GAP_X, TILE_X1, TILE_Y1 = 770541.68, 770550.0, 6277550.0


@pytest.fixture(scope="module")
def runs(montpellier_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e")
    results = {}
    for n in (2, 1):
        mesh, report = str(out / f"mesh-n{n}.ply"), str(out / f"report-n{n}.json")
        proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--grid", GRID,
                             "--depth", DEPTH, "--threads", "1", "--report", report],
                            n=n, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        results[n] = (mesh, json.load(open(report)))
    return results


@pytest.mark.slow
def test_mesh_is_large_and_close_to_the_points(runs, montpellier_store):
    mesh = read_mesh(runs[2][0])
    assert mesh.n_triangles >= 1_000_000
    meta = read_meta(montpellier_store)
    b = meta.bbox
    with StoreReader(meta) as reader:
        points = reader.read_box(Box(b[0], b[1], b[3], b[4], closed_x=True, closed_y=True)).xyz
    figures = evaluate(mesh, points, sample=100_000)
    assert figures["distance_mean"] < 0.25, figures
    assert figures["distance_p95"] < 0.5, figures


@pytest.mark.slow
def test_data_gap_stays_open(runs):
    mesh = read_mesh(runs[2][0])
    c = mesh.vertices[mesh.triangles].mean(axis=1)
    # nothing deeper than 1 m inside the gap (measured from the data on its three sides)
    deep = (c[:, 0] > GAP_X + 1.0) & (c[:, 0] < TILE_X1 - 1.0) & (c[:, 1] < TILE_Y1 - 1.0)
    assert deep.sum() == 0
    # ... while the data next to it is meshed
    beside = (c[:, 0] > GAP_X - 5) & (c[:, 0] < GAP_X) & (c[:, 1] < TILE_Y1)
    assert beside.sum() > 1000


@pytest.mark.slow
def test_one_and_two_ranks_give_the_same_mesh(runs):
    with open(runs[1][0], "rb") as a, open(runs[2][0], "rb") as b:
        assert a.read() == b.read()  # byte-identical: tolerance zero


@pytest.mark.slow
def test_seams_are_stitched(runs, montpellier_store, tmp_path):
    """The default merge closes most of the cracks that cropping leaves along the seams."""
    from mpirecon.quality import seam_figures, seam_lines

    crop = str(tmp_path / "crop.ply")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", crop, "--grid", GRID,
                         "--depth", DEPTH, "--threads", "1", "--merge", "crop"], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    xs, ys = seam_lines(read_meta(montpellier_store).bbox_xy, 2, 2)
    stitched = seam_figures(read_mesh(runs[2][0]), xs, ys)
    cropped = seam_figures(read_mesh(crop), xs, ys)
    assert stitched["boundary_edges_near_seams"] * 5 < cropped["boundary_edges_near_seams"]
    assert stitched["non_manifold_edges"] <= cropped["non_manifold_edges"] * 1.1 + 10
    seams = runs[2][1]["seams"]
    assert len(seams) == 4 and all(s["strip_triangles"] > 100 for s in seams)
    assert all(0 < s["largest_gap"] <= s["tolerance"] for s in seams)


@pytest.mark.slow
def test_report_follows_the_contract(runs):
    report = runs[2][1]
    assert report["ranks_used"] == 2
    assert len(report["chunks"]) == 4 and {c["rank"] for c in report["chunks"]} == {0, 1}
    for c in report["chunks"]:
        assert set(c) >= {"id", "rank", "core", "points", "triangles", "seconds", "status"}
        assert c["status"] == "done" and len(c["core"]) == 4
    assert sum(c["points"] for c in report["chunks"]) == 405_937
    assert [r["rank"] for r in report["ranks"]] == [0, 1]
    assert all(r["peak_rss_bytes"] > 0 and r["seconds"] > 0 for r in report["ranks"])
    seam = report["totals"]["seam_triangles"]
    assert report["totals"]["triangles"] == sum(c["triangles"] for c in report["chunks"]) + seam
    assert seam >= sum(s["strip_triangles"] for s in report["seams"]) > 0
    assert report["configuration"]["grid"] == GRID
    assert report["configuration"]["poisson"]["depth"] == int(DEPTH)
    assert 0.1 < report["resolved"]["cell"] < 0.2  # depth 9 for an 82.5 m chunk
    assert 0.2 < report["resolved"]["support_radius"] < 0.5
    assert os.path.getsize(runs[2][0]) > 0
