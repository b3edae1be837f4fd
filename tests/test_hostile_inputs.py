"""The hostile-input suite (docs/reliability.md lists every case and its behaviour): each run
under mpirun -n 2 ends in seconds with a message naming the file or chunk, the documented exit
status, and no partial output. Cases already covered elsewhere are named in the docs."""

import json
import os
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from conftest import mpi_env, run_mpirecon

MESH_ARGS = ["--threads", "1", "--depth", "7", "-q"]


def make_store(tmp_path, name, xyz):
    from mpirecon.store.ingest import ingest

    np.save(tmp_path / f"{name}.npy", np.asarray(xyz, dtype=np.float64))
    path = str(tmp_path / f"{name}.h5")
    ingest([str(tmp_path / f"{name}.npy")], path)
    return path


def plane(n, x0, x1, y0, y1, seed=0, z0=0.0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)
    return np.column_stack([x, y, z0 + 0.05 * np.sin(x) + 0.05 * np.cos(y)])


def no_leftovers(directory):
    return not [f for f in os.listdir(directory) if ".tmp-" in f]


def reconstruct(store, out, *flags, n=2, report=None, **kwargs):
    args = ["reconstruct", store, "-o", str(out), *MESH_ARGS, *flags]
    if report:
        args += ["--report", str(report)]
    started = time.monotonic()
    proc = run_mpirecon(args, n=n, timeout=120, **kwargs)
    assert time.monotonic() - started < 90
    return proc


def error_line(proc):
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("mpirecon: error:")]
    assert lines, proc.stderr[-3000:]
    return lines[0]


def test_a_chunk_of_one_repeated_point_fails_alone(tmp_path):
    # chunk 1 (x from 10 to 20, read from 9.5) holds 800 copies of its corner point only
    xyz = np.vstack([plane(3000, 0, 9, 0, 10), np.tile([20.0, 10.0, 0.0], (800, 1))])
    store, out = make_store(tmp_path, "dup", xyz), tmp_path / "m.ply"
    proc = reconstruct(store, out, "--grid", "2x1")
    assert proc.returncode == 3
    assert "chunk 1" in error_line(proc) and "one position" in error_line(proc)
    assert b"mpirecon INCOMPLETE: chunks 1 failed" in open(out, "rb").read(2000)


def test_chunks_with_0_1_2_and_fewer_than_k_points_are_empty(tmp_path):
    rng = np.random.default_rng(3)
    few = np.column_stack([rng.uniform(45, 50, 10), rng.uniform(4, 6, 10), np.zeros(10)])
    few[0] = (50.0, 5.0, 0.0)  # the box's max corner: chunk 4 holds it
    xyz = np.vstack([plane(3000, 0, 9.4, 0, 10), [[25.0, 5.0, 0.0]],
                     [[35.0, 5.0, 0.0], [35.0, 6.0, 0.0]], few])
    store, out, report = make_store(tmp_path, "few", xyz), tmp_path / "m.ply", tmp_path / "r.json"
    proc = reconstruct(store, out, "--grid", "5x1", report=report)
    assert proc.returncode == 0, proc.stderr[-3000:]
    chunks = {c["id"]: c for c in json.load(open(report))["chunks"]}
    assert chunks[0]["status"] == "done" and chunks[0]["triangles"] > 1000
    for cid, points in ((1, 0), (2, 1), (3, 2), (4, 10)):
        assert chunks[cid]["status"] == "empty" and chunks[cid]["points"] == points
        assert f"{points} points, fewer than" in chunks[cid]["message"]


@pytest.mark.parametrize("name,scale,offset", [("huge", 100.0, 1e7), ("tiny", 1e-6, 0.0)])
def test_huge_coordinates_and_tiny_extents_mesh(tmp_path, name, scale, offset):
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 1, (2, 3000))
    xyz = np.column_stack([offset + scale * u, offset + scale * v, 0.05 * scale * np.sin(6 * u)])
    store, out, report = make_store(tmp_path, name, xyz), tmp_path / "m.ply", tmp_path / "r.json"
    proc = reconstruct(store, out, "--grid", "2x2", report=report)
    assert proc.returncode == 0, proc.stderr[-3000:]
    from mpirecon.output.read import read_mesh

    mesh = read_mesh(str(out))
    assert mesh.n_triangles > 2000
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    margin = 0.1 * scale
    assert np.all(mesh.vertices[:, :2] >= lo[:2] - margin)
    assert np.all(mesh.vertices[:, :2] <= hi[:2] + margin)


def test_an_empty_row_of_chunks(tmp_path):
    xyz = np.vstack([plane(2500, 0, 30, 0, 9.5), plane(2500, 0, 30, 20.5, 30, seed=1)])
    store, out, report = make_store(tmp_path, "gap", xyz), tmp_path / "m.ply", tmp_path / "r.json"
    proc = reconstruct(store, out, "--grid", "3x3", report=report)
    assert proc.returncode == 0, proc.stderr[-3000:]
    chunks = {c["id"]: c for c in json.load(open(report))["chunks"]}
    assert [chunks[i]["status"] for i in (3, 4, 5)] == ["empty"] * 3
    assert all(chunks[i]["status"] == "done" for i in (0, 1, 2, 6, 7, 8))


def _truncate(path):
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.truncate(size // 2)


def _replace(name, data):
    def mutate(path):
        with h5py.File(path, "a") as f:
            del f[name]
            f[name] = data(f)
    return mutate


def _scramble_index(path):
    with h5py.File(path, "a") as f:
        offsets = f["index/cell_offsets"][...]
        offsets[len(offsets) // 2] = offsets[-1] + 5
        f["index/cell_offsets"][...] = offsets


@pytest.mark.parametrize("mutate,pattern", [
    (_truncate, "not a readable HDF5 file"),
    (_replace("points/xyz", lambda f: np.zeros((int(f.attrs["point_count"]), 3), np.float32)),
     "expected"),
    (_replace("points/xyz", lambda f: np.zeros((int(f.attrs["point_count"]), 2))), "expected"),
    (_replace("points/intensity", lambda f: np.zeros(3, np.uint16)), "/points/intensity"),
    (lambda path: _delete(path), "no /points"),
    (_scramble_index, "cell index is corrupt"),
], ids=["truncated", "xyz-float32", "xyz-2-columns", "short-attribute", "no-xyz", "bad-index"])
def test_broken_stores_are_refused_on_every_rank(tmp_path, mutate, pattern):
    xyz = plane(2000, 0, 10, 0, 10)
    np.save(tmp_path / "p.npy", xyz)
    from mpirecon.store.ingest import ingest

    store = str(tmp_path / "s.h5")
    ingest([str(tmp_path / "p.npy")], store)
    with h5py.File(store, "a") as f:  # an attribute to break
        f["points/intensity"] = np.zeros(len(xyz), np.uint16)
    mutate(store)
    out = tmp_path / "m.ply"
    proc = reconstruct(store, out, "--grid", "2x2")
    assert proc.returncode == 2, proc.stderr[-3000:]
    line = error_line(proc)
    assert "s.h5" in line and pattern in line, line
    assert not out.exists() and no_leftovers(tmp_path)


def _delete(path):
    with h5py.File(path, "a") as f:
        del f["points/xyz"]


def ply_faces_without_vertices(path):
    with open(path, "wb") as fh:
        fh.write(b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty double x\n"
                 b"property double y\nproperty double z\nelement face 2\n"
                 b"property list uchar int vertex_indices\nend_header\n")
        fh.write(np.array([(3, 0, 1, 2), (3, 2, 1, 3)], dtype=[("n", "u1"), ("a", "<i4"),
                                                                ("b", "<i4"),
                                                                ("c", "<i4")]).tobytes())


def test_a_ply_with_faces_but_no_vertices(tmp_path, montpellier_store):
    bad = str(tmp_path / "faces.ply")
    ply_faces_without_vertices(bad)
    proc = run_mpirecon(["ingest", bad, "-o", str(tmp_path / "s.h5")], n=2, timeout=60)
    assert proc.returncode == 2 and "faces.ply" in error_line(proc)
    assert not (tmp_path / "s.h5").exists()
    for args in (["evaluate", bad, montpellier_store], ["preview", bad, "-o",
                                                        str(tmp_path / "p.png")]):
        proc = run_mpirecon(args, timeout=60)
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert "faces.ply" in error_line(proc) and "vertices" in error_line(proc)
    assert not (tmp_path / "p.png").exists()


def test_unwritable_output_is_refused_before_any_work(montpellier_store, tmp_path):
    for out in ("/proc/mpirecon-test.ply", str(tmp_path / "missing" / "m.ply")):
        proc = reconstruct(montpellier_store, out, "--grid", "2x2")
        assert proc.returncode == 2 and out in error_line(proc)
        assert "points," not in proc.stderr  # refused before the plan: nothing was read


# Each rank, once MPI has started (the runtime's own shared-memory files are made by then), may
# grow files to 3 MB only, as on a full disk; writing past that fails with EFBIG instead of
# killing the process (SIGXFSZ ignored). The limit applies to the ranks, not to mpirun.
SMALL_FILES = """
import resource, signal, sys
from mpi4py import MPI
resource.setrlimit(resource.RLIMIT_FSIZE, (3_000_000, 3_000_000))
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
from mpirecon.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_full_disk_leaves_no_mesh_and_says_so(montpellier_store, tmp_path):
    out = tmp_path / "m.ply"
    cmd = ["mpirun", "-n", "2", "--bind-to", "none", sys.executable, "-c", SMALL_FILES,
           "reconstruct", montpellier_store, "-o", str(out), "--grid", "2x2", *MESH_ARGS]
    started = time.monotonic()
    proc = subprocess.run(cmd, env=mpi_env(), capture_output=True, text=True, timeout=120)
    assert time.monotonic() - started < 90
    assert proc.returncode == 2, proc.stderr[-3000:]
    line = error_line(proc)
    assert "cannot write the mesh" in line and "m.ply" in line
    assert not out.exists() and no_leftovers(tmp_path)


@pytest.mark.parametrize("flags,pattern", [
    (["--grid", "2x2", "--knn", "many"], "expected an integer"),
    (["--overlap", "lots"], "expected a number"),
    (["--chunk-timeout", "soon"], "expected a number"),
    (["--max-memory-per-rank", "plenty"], "memory must look like"),
    (["--chunk-timeout", "0"], "--chunk-timeout must be a positive number"),
    (["--depth", "8", "--resolution", "0.5"], "not allowed with"),
    (["--chunks", "1", "--workdir", "W"], "--chunks writes only into --workdir"),
])
def test_bad_values_and_exclusive_flags(montpellier_store, tmp_path, flags, pattern):
    out = tmp_path / "m.ply"
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", str(out), *flags], n=2,
                        timeout=60, cwd=str(tmp_path))
    assert proc.returncode == 2 and pattern in error_line(proc), proc.stderr[-2000:]
    assert not out.exists()
