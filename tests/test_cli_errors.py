"""Bad input under ``mpirun -n 2``: a one-line error, a non-zero exit, no output, in seconds."""

import os
import time

import h5py
import numpy as np
import pytest

from conftest import run_mpirecon


def assert_clean_failure(proc, out_path, started, pattern):
    assert proc.returncode != 0, proc.stdout + proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("mpirecon: error:")]
    assert errors, proc.stderr
    assert pattern in errors[0], errors[0]
    assert len(errors[0]) < 400
    assert time.monotonic() - started < 60
    assert not os.path.exists(out_path)
    leftovers = [f for f in os.listdir(os.path.dirname(out_path)) if ".tmp-" in f]
    assert not leftovers


@pytest.fixture
def no_index_store(montpellier_store, tmp_path):
    import shutil
    path = tmp_path / "noindex.h5"
    shutil.copy(montpellier_store, path)
    with h5py.File(path, "a") as f:
        del f["index"]
    return str(path)


@pytest.mark.parametrize("extra,pattern", [
    (["--grid", "0x3"], "grid"),
    (["--grid", "banana"], "grid"),
    (["--overlap", "-0.1"], "overlap"),
    (["--overlap", "0.6"], "overlap"),
    (["--depth", "0"], "depth"),
    (["--depth", "17"], "depth"),
    (["--depth", "nine"], "depth"),
    (["--depth", "8", "--resolution", "0.5"], "not allowed with"),
    (["--method", "nope"], "method"),
    (["--merge", "glue"], "merge"),
    (["--seam-tolerance", "-1"], "seam-tolerance"),
])
def test_bad_flags(montpellier_store, tmp_path, extra, pattern):
    out = str(tmp_path / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", out, *extra], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, pattern)


def test_missing_store(tmp_path):
    out = str(tmp_path / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", str(tmp_path / "nope.h5"), "-o", out], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, "no such file")


def test_store_without_index(no_index_store, tmp_path):
    out = str(tmp_path / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", no_index_store, "-o", out], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, "no cell index")


def test_output_directory_missing(montpellier_store, tmp_path):
    out = str(tmp_path / "nodir" / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", out], n=2, timeout=60)
    assert proc.returncode != 0 and "does not exist" in proc.stderr
    assert time.monotonic() - t0 < 60 and not os.path.exists(out)


@pytest.mark.parametrize("name,content,pattern", [
    ("points.foo", "1 2 3\n", "unsupported format"),
    ("empty.xyz", "", "no points"),
    ("missing.laz", None, "no such file"),
])
def test_ingest_bad_inputs(tmp_path, name, content, pattern):
    src = tmp_path / name
    if content is not None:
        src.write_text(content)
    out = str(tmp_path / "store.h5")
    t0 = time.monotonic()
    proc = run_mpirecon(["ingest", str(src), "-o", out], timeout=60)
    assert_clean_failure(proc, out, t0, pattern)


def test_ingest_refuses_to_run_on_several_ranks(tmp_path):
    np.save(tmp_path / "p.npy", np.random.default_rng(0).uniform(0, 1, (100, 3)))
    out = str(tmp_path / "store.h5")
    t0 = time.monotonic()
    proc = run_mpirecon(["ingest", str(tmp_path / "p.npy"), "-o", out], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, "runs in one process")


def test_evaluate_prints_the_figures(tmp_path):
    import json

    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 20, 6000), rng.uniform(0, 10, 6000)
    np.save(tmp_path / "t.npy", np.column_stack([x, y, 0.3 * np.sin(x / 3)]))
    store, mesh = str(tmp_path / "t.h5"), str(tmp_path / "t.ply")
    assert run_mpirecon(["ingest", str(tmp_path / "t.npy"), "-o", store]).returncode == 0
    proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--grid", "2x1", "--depth", "6"], n=1)
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = run_mpirecon(["evaluate", mesh, store, "--grid", "2x1"])
    assert proc.returncode == 0, proc.stderr[-2000:]
    figures = json.loads(proc.stdout)
    assert figures["triangles"] > 1000 and figures["distance_mean"] < 0.05
    assert {"boundary_edges", "non_manifold_edges", "boundary_edges_near_seams"} <= set(figures)
