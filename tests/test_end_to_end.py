"""The whole job on the Montpellier tiles, under mpirun -n 2 and -n 1, asserted on the mesh."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import run_mpirecon, without_open3d

from mpirecon.geometry.distance import evaluate, mesh_to_mesh
from mpirecon.geometry.grid import Box
from mpirecon.geometry.topology import edge_use_counts
from mpirecon.output.read import read_mesh
from mpirecon.store.format import read_meta
from mpirecon.store.reader import StoreReader

GRID, DEPTH = "2x2", "9"
# the mesh made with Open3D's normals against the default's: |triangles ratio - 1|, and the
# distances both ways in cells (measured 2026-12-24: 7.4e-6, mean 1.1e-4, p95 5.7e-5; the
# normals differ in rounding only, the meshes in a few vertices)
OPEN3D_NORMALS = {"triangles": 5e-5, "mean": 5e-4, "p95": 3e-4}
# the module's fixture makes three whole runs, which count against the first test's time limit
# (about 200 s on a 2-core machine: one rank solves every slab of the default one after the other)
pytestmark = pytest.mark.timeout(1200)
# Tile 77050_627755 holds no point beyond this x (a real gap in the block, see PROVENANCE.md)
GAP_X, TILE_X1, TILE_Y1 = 770541.68, 770550.0, 6277550.0


@pytest.fixture(scope="module")
def runs(montpellier_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e")
    results = {}
    for n in (2, 1):
        mesh, report = str(out / f"mesh-n{n}.ply"), str(out / f"report-n{n}.json")
        # the default solve's slabs follow the problem, not the ranks: the two runs make the
        # same mesh
        proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--grid", GRID,
                             "--depth", DEPTH, "--threads", "1", "--report", report],
                            n=n, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        results[n] = (mesh, json.load(open(report)))
    h5, tiles = str(out / "mesh.h5"), str(out / "tiles")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", h5, "--grid", GRID,
                         "--depth", DEPTH, "--threads", "1", "--tiles", tiles], n=2, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results["h5"] = (h5, tiles, proc.stderr)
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
    # measured 0.0551 m and 0.2077 m (2026-12-24; docs 0.054 / 0.208): about 20% of margin for
    # another machine's floating point and build of the solver, no more
    assert figures["distance_mean"] < 0.065, figures
    assert figures["distance_p95"] < 0.25, figures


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
def test_one_and_two_ranks_give_the_same_mesh_by_default(runs):
    """The default solve, one thread per rank, on 1 and on 2 ranks: the same bytes (the slabs
    follow the problem, never the ranks)."""
    with open(runs[1][0], "rb") as a, open(runs[2][0], "rb") as b:
        assert a.read() == b.read()  # byte-identical: tolerance zero


@pytest.mark.slow
def test_seams_are_seamless_and_cropping_is_not(runs, montpellier_store, tmp_path):
    """The default (one distributed solve, cut into the chunks and welded back) leaves a
    fraction of the open edges that cropping the same chunks leaves along the seams; its seam
    rows count the vertices made one, with nothing apart before (gap 0)."""
    from mpirecon.merge.quality import seam_figures, seam_lines

    crop = str(tmp_path / "crop.ply")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", crop, "--grid", GRID,
                         "--depth", DEPTH, "--threads", "1", "--merge", "crop"], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    seams = seam_lines(read_meta(montpellier_store).bbox_xy, 2, 2)
    seamless = seam_figures(read_mesh(runs[2][0]), seams)
    cropped = seam_figures(read_mesh(crop), seams)
    assert seamless["boundary_edges_near_seams"] * 5 < cropped["boundary_edges_near_seams"]
    assert seamless["non_manifold_edges"] <= cropped["non_manifold_edges"] * 1.1 + 10
    report = runs[2][1]
    rows = report["seams"]
    sides = sorted((r["axis"], tuple(r["chunks"])) for r in rows if r["axis"] != "corner")
    assert sides == [("x", (0, 1)), ("x", (2, 3)), ("y", (0, 2)), ("y", (1, 3))]
    assert all(r["welded_vertices"] > 100 and r["largest_gap"] == 0 for r in rows
               if r["axis"] != "corner")
    assert sum(r["welded_vertices"] for r in rows) == report["quality"]["welded_vertices"]
    assert report["totals"]["seam_triangles"] == 0  # no strips: nothing to close


@pytest.mark.slow
def test_chunk_by_chunk_seams_are_zipped(montpellier_store, tmp_path):
    """--solver open3d (what runs with a work directory use): each chunk solved alone, clipped
    at its box and zipped to its neighbours; the strips close most of the cracks that cropping
    leaves, and the report's rows say what stays open on the seam planes."""
    from mpirecon.merge.quality import seam_figures, seam_lines

    made = {}
    for merge in ("zip", "crop"):
        mesh, report = str(tmp_path / f"{merge}.ply"), str(tmp_path / f"{merge}.json")
        proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--grid", GRID,
                             "--depth", DEPTH, "--threads", "1", "--solver", "open3d",
                             "--merge", merge, "--report", report, "-q"], n=2, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        made[merge] = (read_mesh(mesh), json.load(open(report)))
    seams = seam_lines(read_meta(montpellier_store).bbox_xy, 2, 2)
    stitched = seam_figures(made["zip"][0], seams)
    cropped = seam_figures(made["crop"][0], seams)
    assert stitched["boundary_edges_near_seams"] * 5 < cropped["boundary_edges_near_seams"]
    assert stitched["non_manifold_edges"] <= cropped["non_manifold_edges"] * 1.1 + 10
    mesh, report = made["zip"]
    rows = report["seams"]
    assert len(rows) == 4 and all(s["strip_triangles"] > 100 for s in rows)
    assert all(0 < s["largest_gap"] <= s["tolerance"] for s in rows)
    # strips are counted per seam before welding; welding collapses many of them
    seam = report["totals"]["seam_triangles"]
    assert report["totals"]["triangles"] == sum(c["triangles"] for c in report["chunks"]) + seam
    assert seam == report["quality"]["strip_triangles"] > 0
    assert sum(s["strip_triangles"] for s in rows) > seam
    # what the rows say stays open on the seam planes is what the file has there
    edges, uses = edge_use_counts(mesh.triangles)
    ends = mesh.vertices[edges[uses == 1]]
    on_plane = np.zeros(len(ends), dtype=bool)
    for axis, at, _, _ in seams:
        on_plane |= (ends[:, :, int(axis)] == at).all(axis=1)
    assert on_plane.sum() == sum(s["open_border_edges"] + s["open_strip_edges"] for s in rows)
    # welded: most vertices on the seam planes are shared by the two chunks, not doubled
    xs, ys = seams[seams[:, 0] == 0, 1], seams[seams[:, 0] == 1, 1]
    seam_xyz = mesh.vertices[np.isin(mesh.vertices[:, 0], xs) | np.isin(mesh.vertices[:, 1], ys)]
    welded = report["quality"]["welded_vertices"]
    assert welded > 0.3 * len(seam_xyz)
    assert len(seam_xyz) - len(np.unique(seam_xyz, axis=0)) <= 0.01 * welded


@pytest.mark.slow
def test_kd_split_is_balanced_and_its_seams_are_stitched(montpellier_store, tmp_path):
    """--split balanced, 3x3 on 2 ranks: each column has its own rows (T junctions on the
    column lines), every chunk holds about the same number of points, and the zipped seams
    leave a fraction of the open edges that cropping the same chunks leaves."""
    from mpirecon.geometry.grid import interior_seams
    from mpirecon.merge.quality import seam_figures

    figures = {}
    for merge in ("zip", "crop"):
        mesh, report = str(tmp_path / f"{merge}.ply"), str(tmp_path / f"{merge}.json")
        proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--grid", "3x3",
                             "--split", "balanced", "--depth", "8", "--threads", "1",
                             "--merge", merge, "--report", report, "-q"], n=2, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        rep = json.load(open(report))
        lines = rep["resolved"]["grid_lines"]
        assert np.array(lines["y"]).shape == (3, 4)  # a row set per column
        assert len({tuple(col[1:-1]) for col in lines["y"]}) == 3  # ... and they differ
        seams = interior_seams((lines["x"], lines["y"]))
        figures[merge] = seam_figures(read_mesh(mesh), seams)
        core = [c["points"] for c in rep["chunks"]]
    assert max(core) / np.mean(core) < 1.10 and min(core) / np.mean(core) > 0.9, core
    zipped, cropped = figures["zip"], figures["crop"]
    assert zipped["boundary_edges_near_seams"] * 5 < cropped["boundary_edges_near_seams"]
    assert zipped["non_manifold_edges"] <= cropped["non_manifold_edges"] * 1.1 + 10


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
    assert report["totals"]["triangles"] == sum(c["triangles"] for c in report["chunks"])
    assert report["resolved"]["solver"] == {"asked": "auto", "used": "distributed",
                                            "why": "one solve over all chunks: seamless"}
    solve = report["resolved"]["distributed_solve"]
    # the solve takes every point but the duplicates each chunk left out (exact copies here)
    merged = sum(c["duplicates_merged"] for c in report["chunks"])
    assert 0 < merged < 100
    assert solve["points"] == 405_937 - merged
    one_rank = runs[1][1]["resolved"]["distributed_solve"]
    assert solve["slabs"] == one_rank["slabs"] and solve["partition_depth"] >= 5
    assert len(solve["slab_boundaries"]) == solve["slabs"] - 1
    assert solve["solver_peak_rss_bytes"] > 0 and solve["server_peak_rss_bytes"] > 0
    assert report["configuration"]["grid"] == GRID
    assert report["configuration"]["poisson"]["depth"] == int(DEPTH)
    assert 0.1 < report["resolved"]["cell"] < 0.2  # depth 9 for an 82.5 m chunk
    assert 0.2 < report["resolved"]["support_radius"] < 0.5
    assert os.path.getsize(runs[2][0]) > 0


@pytest.mark.slow
def test_report_quality_is_the_written_mesh(runs, montpellier_store):
    """The figures the run reports (put together from per-chunk pieces) are those of the file."""
    import numpy as np
    from test_weld import components

    from mpirecon.merge.quality import seam_figures, seam_lines

    mesh = read_mesh(runs[2][0])
    seams = seam_lines(read_meta(montpellier_store).bbox_xy, 2, 2)
    direct = seam_figures(mesh, seams)
    q = runs[2][1]["quality"]
    assert q["vertices"] == mesh.n_vertices and q["triangles"] == mesh.n_triangles
    assert q["open_edges"] == direct["boundary_edges"]
    assert q["open_edges_near_seams"] == direct["boundary_edges_near_seams"]
    assert q["non_manifold_edges"] == direct["non_manifold_edges"]
    assert q["components"] == components(mesh)
    # welded: near the seam lines no two vertices of the file at one position (the chunks'
    # shared vertices are one); elsewhere only the solver's own few (6 of 1.08 million here)
    assert q["welded_vertices"] > 1000
    _, first, count = np.unique(mesh.vertices, axis=0, return_index=True, return_counts=True)
    doubled = mesh.vertices[first[count > 1]]
    assert len(doubled) < 1e-4 * mesh.n_vertices
    xs, ys = seams[seams[:, 0] == 0, 1], seams[seams[:, 0] == 1, 1]  # the seams' positions
    near = (np.abs(doubled[:, :1] - xs).min(axis=1, initial=np.inf) < 0.5) | \
        (np.abs(doubled[:, 1:2] - ys).min(axis=1, initial=np.inf) < 0.5)
    assert not near.any(), doubled[near]
    assert mesh.normals is not None
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-5)
    # a city seen from above: mostly up (median 0.882 with the distributed solve, 0.908 with
    # Open3D's chunks: PoissonRecon 18.75 makes 6% more, smaller triangles here)
    assert np.median(mesh.normals[:, 2]) > 0.85


@pytest.mark.slow
def test_hdf5_output_and_tiles(runs):
    import numpy as np

    h5, tiles, stderr = runs["h5"]
    ply, report = runs[2][0], runs[2][1]
    a, b = read_mesh(ply), read_mesh(h5)
    np.testing.assert_array_equal(a.vertices, b.vertices)  # float64, georeferenced
    np.testing.assert_array_equal(a.triangles, b.triangles)
    np.testing.assert_array_equal(a.normals, b.normals)
    assert "mesh quality:" in stderr
    # progress from both ranks, as chunks finish, up to all of them
    progress = [ln for ln in stderr.splitlines() if "progress:" in ln]
    assert len(progress) == 4 and "4/4 chunks" in progress[-1] and "s left" in progress[-1]
    index = json.load(open(os.path.join(tiles, "tiles.json")))["tiles"]
    assert [t["id"] for t in index] == [0, 1, 2, 3]
    for tile, chunk in zip(index, report["chunks"]):
        mesh = read_mesh(os.path.join(tiles, tile["file"]))
        assert mesh.n_triangles == tile["triangles"] == chunk["triangles"]
        # whole triangles of the one solve's mesh, by centroid: a tile reaches at most one
        # cell past its core box (the welded file has each triangle once)
        x0, y0, x1, y1 = chunk["core"]
        cell = report["resolved"]["cell"]
        assert Box(x0 - cell, y0 - cell, x1 + cell, y1 + cell, closed_x=True,
                   closed_y=True).contains(mesh.vertices[:, 0], mesh.vertices[:, 1]).all()


@pytest.mark.slow
@pytest.mark.parametrize("method,flag", [("bpa", "radii"), ("alpha", "alpha")])
def test_pivoting_and_alpha_end_to_end(montpellier_store, tmp_path, method, flag):
    """Ball pivoting and alpha shapes on the example, 2 ranks, automatic parameters, which the
    report states per chunk."""
    mesh_path, report_path = str(tmp_path / "m.ply"), str(tmp_path / "r.json")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh_path, "--grid", GRID,
                         "--method", method, "--threads", "1", "--report", report_path], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.load(open(report_path))
    spacing = report["resolved"]["point_spacing"]
    assert 0.05 < spacing < 0.5
    for chunk in report["chunks"]:
        assert chunk["status"] == "done" and chunk[flag]
    mesh = read_mesh(mesh_path)
    assert mesh.n_triangles > 300_000
    # pivoting and alpha shapes keep input points as vertices: every vertex off the seam
    # planes is a point of the store
    meta = read_meta(montpellier_store)
    b = meta.bbox
    with StoreReader(meta) as reader:
        points = reader.read_box(Box(b[0], b[1], b[3], b[4], closed_x=True, closed_y=True)).xyz
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(mesh.vertices[::50])
    assert np.quantile(d, 0.9) == 0.0


@pytest.mark.slow
def test_the_default_path_runs_with_open3d_unimportable_in_every_process(runs, montpellier_store,
                                                                          tmp_path):
    """Open3D hidden from every process (tests/no_open3d, as where it is not installed): the
    default reconstruct with its report and 3D Tiles, evaluate and preview run, and the mesh
    is the same, to the byte, as with Open3D importable; a method that needs it is refused
    before any work, naming the flag and the extra. (The ingest without Open3D: the install
    test's, tests/test_install.py, where none is installed.)"""
    env = without_open3d()
    hidden = subprocess.run([sys.executable, "-c", "import open3d"], env=env,
                            capture_output=True, text=True)
    assert hidden.returncode != 0 and "hidden by tests/no_open3d" in hidden.stderr
    store, mesh = montpellier_store, str(tmp_path / "m.ply")
    proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--grid", GRID, "--depth", DEPTH,
                         "--threads", "1", "--report", str(tmp_path / "r.json"),
                         "--3dtiles", str(tmp_path / "3dtiles")], n=2, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Open3D 0.20 or newer is not installed on every rank" in proc.stderr
    assert os.path.exists(tmp_path / "3dtiles" / "tileset.json")
    with open(mesh, "rb") as a, open(runs[2][0], "rb") as b:
        assert a.read() == b.read()
    for command in (["evaluate", mesh, store], ["preview", mesh, "-o", str(tmp_path / "p.png")]):
        proc = run_mpirecon(command, env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
    refused = str(tmp_path / "bpa.ply")
    proc = run_mpirecon(["reconstruct", store, "-o", refused, "--method", "bpa"], n=2, env=env)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "--method bpa needs Open3D" in proc.stderr and "mpirecon[open3d]" in proc.stderr
    assert not os.path.exists(refused)


@pytest.mark.slow
def test_open3ds_normals_make_the_same_mesh_to_a_thousandth_of_a_cell(runs, montpellier_store,
                                                                      tmp_path):
    """The default path's normals (scipy's k-d tree and numpy's PCA) against Open3D's (its kNN
    search with 16 neighbours, oriented to +z): a store that carries Open3D's normals for the
    same points makes the same mesh, within OPEN3D_NORMALS of the default one."""
    import open3d as o3d

    meta = read_meta(montpellier_store)
    b = meta.bbox
    with StoreReader(meta) as reader:
        xyz = reader.read_box(Box(b[0], b[1], b[3], b[4], closed_x=True, closed_y=True)).xyz
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz - xyz.mean(axis=0)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16), fast_normal_computation=False)
    cloud.orient_normals_to_align_with_direction([0.0, 0.0, 1.0])
    normals = np.asarray(cloud.normals)
    table = np.zeros(len(xyz), dtype=[(n, "f8") for n in ("x", "y", "z", "nx", "ny", "nz")])
    for i, name in enumerate("xyz"):
        table[name], table["n" + name] = xyz[:, i], normals[:, i]
    np.save(tmp_path / "with_normals.npy", table)
    store, mesh = str(tmp_path / "o3d.h5"), str(tmp_path / "o3d.ply")
    proc = run_mpirecon(["ingest", str(tmp_path / "with_normals.npy"), "-o", store])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "normal" in read_meta(store).attributes  # the run takes these, not its own
    proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--grid", GRID, "--depth", DEPTH,
                         "--threads", "1"], n=2, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ours, theirs = read_mesh(runs[2][0]), read_mesh(mesh)
    cell = runs[2][1]["resolved"]["cell"]
    there = mesh_to_mesh(ours, theirs) / cell
    back = mesh_to_mesh(theirs, ours) / cell
    figures = {"triangles": theirs.n_triangles / ours.n_triangles,
               "mean": max(there.mean(), back.mean()),
               "p95": max(np.quantile(there, 0.95), np.quantile(back, 0.95))}
    assert abs(figures["triangles"] - 1) < OPEN3D_NORMALS["triangles"], figures
    assert figures["mean"] < OPEN3D_NORMALS["mean"], figures
    assert figures["p95"] < OPEN3D_NORMALS["p95"], figures
