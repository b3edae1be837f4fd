"""--solver distributed end to end under mpirun: the seam figures on the Montpellier example
(with the real PoissonReconServer and PoissonReconClient that scripts/bootstrap.sh builds),
and failures of the solver's processes (stand-in programs) ending the run on every rank with
no output left behind."""

import glob
import json
import os
import stat
import subprocess

import numpy as np
import pytest
from conftest import REPO, run_mpirecon

from mpirecon.merge.quality import seam_lines
from mpirecon.output.read import read_mesh
from mpirecon.poissonrecon.programs import PATCH_LEVEL, PATCH_STAMP
from mpirecon.store.format import read_meta

RESOLUTION = 0.4  # the example block at depth 9: a solve takes seconds, not minutes


def distributed_run(store, out, grid, n, extra=()):
    report = out.replace(".ply", ".json")
    proc = run_mpirecon(["reconstruct", store, "-o", out, "--grid", grid, "--solver",
                         "distributed", "--resolution", str(RESOLUTION), "--threads", "1",
                         "--report", report, "-q", *extra], n=n, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.load(open(report))


@pytest.mark.slow
def test_distributed_solve_meets_the_seam_figures(montpellier_store, tmp_path):
    """2x2 against 1x1 at the same cell: open edges near the interior seam lines as many (two
    of slack), non-manifold edges no more than the single mesh's, the two meshes within a
    hundredth of a cell; every seam vertex one vertex; coordinates georeferenced. On 1 rank: the same bytes
    (the slabs follow the problem, not the ranks)."""
    import sys

    sys.path.insert(0, os.path.join(REPO, "benchmarks"))
    from benchlib import seam_comparison

    single_path, chunked_path = str(tmp_path / "single.ply"), str(tmp_path / "chunked.ply")
    single_report = distributed_run(montpellier_store, single_path, "1x1", 2)
    report = distributed_run(montpellier_store, chunked_path, "2x2", 2)
    one_rank_path = str(tmp_path / "one-rank.ply")
    one_rank = distributed_run(montpellier_store, one_rank_path, "2x2", 1)
    with open(chunked_path, "rb") as a, open(one_rank_path, "rb") as b:
        assert a.read() == b.read()
    assert one_rank["ranks_used"] == 1
    solve = report["resolved"]["distributed_solve"]
    assert solve["slabs"] == one_rank["resolved"]["distributed_solve"]["slabs"]
    assert solve["solver_peak_rss_bytes"] > 10 * 2**20 and solve["seconds_solve"] > 0
    meta = read_meta(montpellier_store)
    chunked, single = read_mesh(chunked_path), read_mesh(single_path)
    fig, ref, compared = seam_comparison(chunked, single, seam_lines(meta.bbox_xy, 2, 2),
                                         RESOLUTION)
    assert ref["boundary_edges_near_seams"] > 50   # the lines cross open ground and roofs
    # measured (2026-12-24): 81 open edges near the seams against 81, 0 non-manifold edges
    # against 0, and 0.00 cells between the two meshes (mean and 95th percentile): one
    # solve's surface, cut; a stray edge or two of slack, no more
    assert fig["boundary_edges_near_seams"] <= 1.01 * ref["boundary_edges_near_seams"] + 2, fig
    assert fig["non_manifold_edges"] <= ref["non_manifold_edges"], fig
    assert compared["distance_mean_cells"] < 0.01 and compared["distance_p95_cells"] < 0.05
    q = report["quality"]
    assert q["welded_vertices"] > 100 and q["open_edges_near_seams"] == \
        fig["boundary_edges_near_seams"]
    assert single_report["quality"]["welded_vertices"] == 0
    # georeferenced: Montpellier's Lambert-93 coordinates, to the millimetre of the float32
    # solver positions relative to the cube's corner
    lo = np.array(meta.bbox[:2])
    assert (chunked.vertices[:, :2].min(axis=0) > lo - 5).all()
    assert chunked.vertices[:, 0].min() > 770_000 and chunked.vertices[:, 1].min() > 6_277_000
    assert not glob.glob(str(tmp_path / ".mpirecon-solve-*"))  # its files are gone
    # the finished meshes waited on disk (not in every rank's memory until the write), beside
    # the solver's files, and are gone too
    assert report["resolved"]["finished_meshes_wait"] == "on disk"
    assert report["resolved"]["surfaces_wait"] == "on disk"  # the cuts too, until the threshold
    assert not glob.glob(str(tmp_path / ".mpirecon-held-*"))


@pytest.mark.slow
def test_more_slabs_than_32_make_the_same_mesh_on_any_number_of_ranks(montpellier_store,
                                                                      tmp_path):
    """40 slabs (the solver's default partition depth has 32 partitions): 2 ranks (20 slabs
    each, one thread) and 3 ranks give the same bytes; each rank reads only the slab files
    that reach its chunks (a 4x1 grid: columns), and its client computes with one thread."""
    paths = [str(tmp_path / f"n{n}.ply") for n in (2, 3)]
    reports = [distributed_run(montpellier_store, p, "4x1", n, extra=("--solver-slabs", "40"))
               for p, n in zip(paths, (2, 3))]
    with open(paths[0], "rb") as a, open(paths[1], "rb") as b:
        assert a.read() == b.read()
    for report, n in zip(reports, (2, 3)):
        solve = report["resolved"]["distributed_solve"]
        assert solve["slabs"] == 40 and solve["partition_depth"] > 5
        assert sum(solve["slabs_per_rank"]) == 40 and len(solve["slabs_per_rank"]) == n
        assert solve["client_threads"] == [1] * n
        # each slab once, as its client logged it: runs of partitions side by side, and the
        # points its client read (every point once in some slab, beside the two anchors)
        slabs = solve["client_slabs"]
        assert [s["slab"] for s in slabs] == list(range(40))
        assert all(a["partitions"][1] == b["partitions"][0] for a, b in zip(slabs, slabs[1:]))
        assert 0.999 * solve["points"] <= sum(s["points"] for s in slabs) <= solve["points"] + 2
        assert all(s["nodes"] > 0 and s["padding_points"] > 0 for s in slabs)
        # the server's load balance (mpirecon's exact search) said what it did: its largest
        # slab is the largest its clients read, their points with the weights of their
        # partitions' surface (patch level 7), and it held far less than the server
        balance = solve["server_load_balance"]
        assert balance["partitions"] == 2 ** solve["partition_depth"] and balance["slabs"] == 40
        weights = solve["slab_balance_weights"]
        assert len(weights) == 40 and min(weights) > 0
        assert balance["weights_added"] == pytest.approx(sum(weights), abs=1)
        largest = max(s["points"] + w for s, w in zip(slabs, weights))
        assert 0.99 * largest <= balance["largest_slab_points"] <= 1.01 * largest + 2, balance
        assert 0 < balance["peak_bytes"] < 0.1 * solve["server_peak_rss_bytes"], balance
        # the slabs' connections made partition files only where they had points (patch
        # level 5: the points file sorted along the slabs' axis within each chunk), and the
        # merges read each once; upstream's made 40 x 2^p
        assert 40 <= solve["partition_files_made"] == solve["partition_files_read"]
        assert solve["partition_files_made"] <= 0.1 * solve["partition_files"], solve
        # each rank's client solved its share of them, and logged its peak in each step
        assert [sum(s["rank"] == r for s in slabs) for r in range(n)] == solve["slabs_per_rank"]
        # at most its peak as the rank sampled it (the kernel's high-water mark, whose counters
        # are batched: up to 0.06% below the client's own samples here)
        for steps, peak in zip(solve["client_step_peak_bytes"], solve["client_peak_rss_bytes"]):
            assert len(steps) == 4 and 0.5 * peak < max(steps.values()) <= 1.005 * peak, (
                steps, peak)
        # the slabs each rank read: those whose x-range reaches one of its chunks' padded
        # boxes, as the report's chunks say; never all 40 for a rank of one column
        bounds = [-np.inf] + solve["slab_boundaries"] + [np.inf]
        for rank, read in enumerate(solve["slabs_read_per_rank"]):
            boxes = [c["padded"] for c in report["chunks"] if c["rank"] == rank]
            expect = sorted({i for x0, _, x1, _ in boxes for i in range(40)
                             if bounds[i] - RESOLUTION <= x1
                             and bounds[i + 1] + RESOLUTION >= x0})
            assert read == expect, (rank, read, expect)
            assert 0 < len(read) < 40
    assert reports[0]["resolved"]["distributed_solve"]["slabs_per_rank"] == [20, 20]


def turned_block(folder, tiles):
    """The example's tiles turned over their diagonal (x and y swapped about the block's
    corner): 100 m across x and 150 m along y where the example is 150 by 100; and the
    function that turns the turned coordinates back."""
    import laspy

    blocks = [laspy.read(t) for t in tiles]
    x0 = min(float(np.min(b.x)) for b in blocks)
    y0 = min(float(np.min(b.y)) for b in blocks)
    paths = []
    for i, las in enumerate(blocks):
        x, y = np.asarray(las.x), np.asarray(las.y)
        las.x, las.y = x0 + (y - y0), y0 + (x - x0)
        paths.append(os.path.join(folder, f"turned{i}.laz"))
        las.write(paths[-1])

    def back(xyz):
        out = np.array(xyz, dtype=np.float64)
        out[:, 0], out[:, 1] = x0 + (xyz[:, 1] - y0), y0 + (xyz[:, 0] - x0)
        return out
    return paths, back


@pytest.mark.slow
def test_slabs_follow_the_longer_side_on_any_number_of_ranks(montpellier_store,
                                                             montpellier_files, tmp_path):
    """The example turned (longer along y): its slabs follow y (slabs.slab_axis), each rank
    takes a run of rows and reads only the slab files that reach them, 2 and 3 ranks give
    the same bytes, and the mesh is the example's (slabs along x) turned, but for the order
    of the solver's sums (the turn is a reflection): measured 2026-12-24 at 0.4 m, a vertex
    0.0012 m from the other mesh on average, 99% within 0.0136 m."""
    from scipy.spatial import cKDTree

    from mpirecon.store.ingest import ingest

    tiles, back = turned_block(str(tmp_path), montpellier_files)
    turned = str(tmp_path / "turned.h5")
    ingest(tiles, turned)
    paths = [str(tmp_path / f"turned{n}.ply") for n in (2, 3)]
    reports = [distributed_run(turned, p, "1x4", n, extra=("--solver-slabs", "6"))
               for p, n in zip(paths, (2, 3))]
    with open(paths[0], "rb") as a, open(paths[1], "rb") as b:
        assert a.read() == b.read()
    for report in reports:
        solve = report["resolved"]["distributed_solve"]
        assert solve["slab_axis"] == "y" and solve["slabs"] == 6
        assert report["resolved"]["predicted_solve"]["slab_axis"] == "y"
        bounds = [-np.inf] + solve["slab_boundaries"] + [np.inf]
        for rank, read in enumerate(solve["slabs_read_per_rank"]):
            rows = [c for c in report["chunks"] if c["rank"] == rank]
            assert len({c["iy"] for c in rows}) == len(rows)  # a run of rows (one column)
            expect = sorted({i for _, y0, _, y1 in (c["padded"] for c in rows)
                             for i in range(6) if bounds[i] - RESOLUTION <= y1
                             and bounds[i + 1] + RESOLUTION >= y0})
            assert read == expect and 0 < len(read) < 6, (rank, read, expect)
    plain = distributed_run(montpellier_store, str(tmp_path / "plain.ply"), "4x1", 2,
                            extra=("--solver-slabs", "6"))
    assert plain["resolved"]["distributed_solve"]["slab_axis"] == "x"
    ours, theirs = read_mesh(paths[0]), read_mesh(str(tmp_path / "plain.ply"))
    distance, _ = cKDTree(theirs.vertices).query(back(ours.vertices))
    assert distance.mean() < 0.002 and np.percentile(distance, 99) < 0.02
    assert abs(len(ours.triangles) / len(theirs.triangles) - 1) < 1e-4


def fake_programs(directory, server_body, client_body):
    """Stand-ins for the solver's two programs (shell scripts)."""
    os.makedirs(directory, exist_ok=True)
    for name, body in (("PoissonReconServer", server_body), ("PoissonReconClient", client_body)):
        path = os.path.join(directory, name)
        with open(path, "w") as fh:
            fh.write("#!/bin/sh\n" + body + "\n")
        os.chmod(path, os.stat(path).st_mode | stat.S_IEXEC)
    with open(os.path.join(directory, PATCH_STAMP), "w") as fh:  # as the build leaves it
        fh.write(f"{PATCH_LEVEL} stand-ins\n")
    return directory


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 20, 8000), rng.uniform(0, 10, 8000)
    np.save(d / "t.npy", np.column_stack([x, y, 0.3 * np.sin(x / 3)]))
    store = str(d / "t.h5")
    assert run_mpirecon(["ingest", str(d / "t.npy"), "-o", store]).returncode == 0
    return store


def run_with_fakes(store, tmp_path, server_body, client_body, extra=(), env=None,
                   solver=("--solver", "distributed")):
    env_dir = fake_programs(str(tmp_path / "bin"), server_body, client_body)
    out = str(tmp_path / "mesh.ply")
    settings = {"MPIRECON_POISSONRECON": env_dir, **(env or {})}
    os.environ.update(settings)
    try:
        proc = run_mpirecon(["reconstruct", store, "-o", out, "--grid", "2x1", *solver,
                             "--depth", "6", *extra], n=2, timeout=120)
    finally:
        for key in settings:
            del os.environ[key]
    return proc, out


def leftovers(tag):
    found = subprocess.run(["pgrep", "-f", tag], capture_output=True, text=True)
    return found.stdout.split()


@pytest.mark.parametrize("server_body, client_body, pattern", [
    # a client that fails while the server waits for it
    ('echo "Server Address: 127.0.0.1:5"; exec sleep 301', 'echo "bad input"; exit 3',
     "client on rank [01] exited with 3"),
    # a server that dies before it listens
    ('echo "cannot bind"; exit 4', "exec sleep 302", "stopped \\(4\\) before listening"),
    # a server that fails after the clients are done
    ('echo "Server Address: 127.0.0.1:5"; sleep 1; exit 6', "exit 0", "server exited with 6"),
    # a server that says it is done but wrote nothing
    ('echo "Server Address: 127.0.0.1:5"; exit 0', "exit 0", "wrote no mesh"),
])
def test_a_failing_solver_process_fails_every_rank_and_leaves_nothing(
        small_store, tmp_path, server_body, client_body, pattern):
    proc, out = run_with_fakes(small_store, tmp_path, server_body, client_body)
    assert proc.returncode != 0
    assert "distributed Poisson solve failed" in proc.stderr or "Poisson server" in \
        proc.stderr or "wrote no mesh" in proc.stderr, proc.stderr[-2000:]
    import re
    assert re.search(pattern, proc.stderr), proc.stderr[-2000:]
    assert not os.path.exists(out)
    assert not [p for p in os.listdir(tmp_path)
                if p.startswith((".mpirecon-solve", ".mpirecon-held", "mesh"))]
    assert not leftovers("sleep 30[12]")  # the processes were stopped with the run


def test_a_solve_past_the_time_limit_is_stopped(small_store, tmp_path):
    proc, out = run_with_fakes(small_store, tmp_path,
                               'echo "Server Address: 127.0.0.1:5"; exec sleep 303',
                               "exec sleep 303", extra=("--solve-timeout", "3"))
    assert proc.returncode != 0 and "past --solve-timeout" in proc.stderr, proc.stderr[-2000:]
    assert not os.path.exists(out) and not leftovers("sleep 303")


def test_clients_that_cannot_reach_the_server_fail_the_run(small_store, tmp_path):
    # the real client retries for ever when it cannot connect; the server never logs one
    proc, out = run_with_fakes(small_store, tmp_path,
                               'echo "Server Address: 10.255.255.1:9"; exec sleep 304',
                               "exec sleep 304",
                               env={"MPIRECON_SOLVER_CONNECT_SECONDS": "3"})
    assert proc.returncode != 0, proc.stderr[-2000:]
    # the small store: 2 slabs (MIN_SLABS), one client per rank
    assert "0 of 2 slab connections reached the server at 10.255.255.1:9" in proc.stderr
    assert "MPIRECON_SOLVER_ADDRESS_PREFIX" in proc.stderr
    assert not os.path.exists(out) and not leftovers("sleep 304")


def test_the_default_falls_back_to_chunk_by_chunk_when_the_solve_fails(small_store, tmp_path):
    """--solver auto (the default): a failed distributed solve costs its seams, not the run;
    the mesh is then the one --solver open3d makes, and the report says why."""
    report = str(tmp_path / "r.json")
    proc, out = run_with_fakes(small_store, tmp_path,
                               'echo "Server Address: 127.0.0.1:5"; exec sleep 305',
                               'echo "bad input"; exit 3', solver=(),
                               extra=("--report", report, "--threads", "1"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "solving the chunks one by one instead" in proc.stderr
    solver = json.load(open(report))["resolved"]["solver"]
    assert solver["asked"] == "auto" and solver["used"] == "open3d"
    assert "exited with 3" in solver["fell_back_because"]
    resolved = json.load(open(report))["resolved"]
    assert "distributed_solve" not in resolved and "surfaces_wait" not in resolved
    assert not leftovers("sleep 305")
    assert not [p for p in os.listdir(tmp_path) if p.startswith((".mpirecon-solve",
                                                                  ".mpirecon-held"))]
    per_chunk = str(tmp_path / "open3d.ply")
    plain = run_mpirecon(["reconstruct", small_store, "-o", per_chunk, "--grid", "2x1",
                          "--solver", "open3d", "--depth", "6", "--threads", "1"], n=2,
                         timeout=120)
    assert plain.returncode == 0, plain.stderr[-2000:]
    with open(out, "rb") as a, open(per_chunk, "rb") as b:
        assert a.read() == b.read()


@pytest.mark.parametrize("extra, pattern", [
    (["--workdir", "W"], "--workdir, --resume and --chunks are not available"),
    (["--method", "bpa"], "is a Poisson solver"),
    (["--solver", "petsc"], "--solver must be one of"),
])
def test_options_the_distributed_solve_refuses(small_store, tmp_path, extra, pattern):
    out = str(tmp_path / "mesh.ply")
    args = ["reconstruct", small_store, "-o", out, "--solver", "distributed", *extra]
    proc = run_mpirecon(args, n=2, timeout=60, cwd=str(tmp_path))
    assert proc.returncode != 0 and pattern in proc.stderr, proc.stderr[-2000:]
    assert not os.path.exists(out)
