"""Parallel, streamed ingest: the same store whatever the number of ranks, every attribute kept,
and bad inputs refused on every rank with nothing left behind."""

import glob
import os

import h5py
import numpy as np
import pytest
from mpi4py import MPI

from mpirecon.errors import InputError, OutputError
from mpirecon.store.format import read_meta
from mpirecon.store.ingest import ingest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TILES = sorted(glob.glob(os.path.join(REPO, "examples", "data", "montpellier", "*.laz")))
AUTZEN = os.path.join(REPO, "tests", "data", "autzen_trim.laz")


def datasets(path):
    with h5py.File(path, "r") as f:
        out = {name: f[f"points/{name}"][...] for name in f["points"]}
        out["cell_offsets"] = f["index/cell_offsets"][...]
        out["attrs"] = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in f.attrs.items()}
    return out


def assert_same_store(a, b):
    da, db = datasets(a), datasets(b)
    assert da.keys() == db.keys()
    for key in da:
        if key == "attrs":
            assert da[key] == db[key]
        else:
            np.testing.assert_array_equal(da[key], db[key])


def leftovers(folder):
    return [f for f in os.listdir(folder) if ".tmp-" in f or "spill" in f]


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("files", [TILES, TILES[:2]], ids=["six-files", "fewer-files-than-ranks"])
def test_parallel_ingest_equals_one_process(comm, shared_dir, files):
    parallel = os.path.join(shared_dir, "parallel.h5")
    meta = ingest(files, parallel, comm=comm, batch=20_000)  # small batches: many windows
    alone = os.path.join(shared_dir, "alone.h5")
    if comm.rank == 0:
        ingest(files, alone, comm=MPI.COMM_SELF, batch=1_000_000)
    comm.Barrier()
    if comm.rank == 0:
        assert_same_store(parallel, alone)
        assert meta.point_count == read_meta(parallel).point_count
        assert not leftovers(shared_dir)
    comm.Barrier()


def structured(cloud_like: dict):
    """All fields of all points as one sorted structured array (a multiset)."""
    fields = [("x", "f8"), ("y", "f8"), ("z", "f8")]
    cols = [cloud_like["xyz"][:, 0], cloud_like["xyz"][:, 1], cloud_like["xyz"][:, 2]]
    for name in ("rgb", "intensity", "classification", "return_number"):
        arr = cloud_like[name]
        if arr.ndim == 2:
            for k in range(3):
                fields.append((f"{name}{k}", arr.dtype.str))
                cols.append(arr[:, k])
        else:
            fields.append((name, arr.dtype.str))
            cols.append(arr)
    rec = np.empty(len(cols[0]), dtype=fields)
    for (name, _), col in zip(fields, cols):
        rec[name] = col
    return np.sort(rec)


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("path", [AUTZEN, TILES[0]], ids=["las1.2-format3-feet",
                                                           "las1.4-montpellier"])
def test_every_attribute_survives(comm, shared_dir, path):
    import laspy

    assert os.path.exists(path), path
    store = os.path.join(shared_dir, "one.h5")
    meta = ingest([path], store, comm=comm, batch=30_000)
    assert {"rgb", "intensity", "classification", "return_number"} <= set(meta.attributes)
    if comm.rank == 0:
        las = laspy.read(path)
        src = {"xyz": np.column_stack([las.x, las.y, las.z]).astype(np.float64),
               "rgb": np.column_stack([las.red, las.green, las.blue]).astype(np.uint16),
               "intensity": np.asarray(las.intensity, np.uint16),
               "classification": np.asarray(las.classification, np.uint8),
               "return_number": np.asarray(las.return_number, np.uint8)}
        d = datasets(store)
        assert np.array_equal(structured(src), structured(d))  # exact, to the input's scale
        assert d["attrs"]["crs"]  # the WKT from the file
    comm.Barrier()


def write_las(path, xyz, wkt=None):
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = xyz.min(axis=0) if len(xyz) else np.zeros(3)
    if wkt:
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(wkt))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(path)


@pytest.mark.mpi(min_size=2)
def test_bad_inputs_fail_on_every_rank_and_leave_nothing(comm, shared_dir):
    out = os.path.join(shared_dir, "bad.h5")
    truncated = os.path.join(shared_dir, "truncated.laz")
    if comm.rank == 0:
        data = open(TILES[0], "rb").read()
        open(truncated, "wb").write(data[: len(data) // 2])
        rng = np.random.default_rng(0)
        write_las(os.path.join(shared_dir, "empty.las"), np.zeros((0, 3)))
        write_las(os.path.join(shared_dir, "crs_a.las"), rng.uniform(0, 10, (500, 3)),
                  'PROJCS["A"]')
        write_las(os.path.join(shared_dir, "crs_b.las"), rng.uniform(0, 10, (500, 3)),
                  'PROJCS["B"]')
        pts = rng.uniform(0, 10, (1000, 3))
        pts[:7, 1] = np.nan
        pts[7:9, 2] = np.inf
        np.save(os.path.join(shared_dir, "nan.npy"), pts)
    comm.Barrier()
    cases = [([TILES[1], truncated], "truncated.laz"),
             ([os.path.join(shared_dir, "empty.las")], "no points"),
             ([os.path.join(shared_dir, "crs_a.las"), os.path.join(shared_dir, "crs_b.las")],
              "different coordinate systems"),
             ([TILES[0]], "does not exist")]
    for inputs, pattern in cases:
        target = out if pattern != "does not exist" else os.path.join(shared_dir, "no", "x.h5")
        expected = OutputError if pattern == "does not exist" else InputError
        with pytest.raises(expected, match=pattern):
            ingest(inputs, target, comm=comm, batch=20_000)
        comm.Barrier()
        assert not os.path.exists(out) and not leftovers(shared_dir)
    # mixed systems when asked for; non-finite points dropped and counted
    meta = ingest([os.path.join(shared_dir, "crs_a.las"), os.path.join(shared_dir, "crs_b.las")],
                  out, comm=comm, allow_mixed_crs=True)
    assert meta.point_count == 1000
    meta = ingest([os.path.join(shared_dir, "nan.npy"), os.path.join(shared_dir, "empty.las")],
                  out, comm=comm)
    assert meta.point_count == 991
    assert [s["dropped_non_finite"] for s in meta.sources] == [9, 0]
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
def test_without_mpi_h5py_rank0_writes_the_same_store(comm, shared_dir, monkeypatch):
    import mpirecon.store.ingest as ingest_module

    monkeypatch.setattr(ingest_module, "mpio_available", lambda: False)
    serial = os.path.join(shared_dir, "rank0.h5")
    ingest(TILES[:3], serial, comm=comm, batch=25_000)
    monkeypatch.undo()
    parallel = os.path.join(shared_dir, "mpio.h5")
    ingest(TILES[:3], parallel, comm=comm, batch=25_000)
    if comm.rank == 0:
        assert_same_store(serial, parallel)
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
def test_outliers_in_z_are_found_alike_whatever_the_ranks(comm, shared_dir):
    # a gently sloping ground at 4 points per m^2 in three files, with points isolated far
    # above and below spread over all of them: each rank searches its own share of the cells
    rng = np.random.default_rng(11)
    n = 4 * 120 * 80
    x, y = rng.uniform(0, 120, n), rng.uniform(0, 80, n)
    ground = np.column_stack([x, y, 0.05 * x + rng.normal(0, 0.05, n)])
    far = ground[rng.choice(n, 30, replace=False)] + np.repeat([[0, 0, 2000.0], [0, 0, -300.0]],
                                                                15, axis=0)
    xyz = np.vstack([ground, far])
    paths = [os.path.join(shared_dir, f"noisy{i}.npy") for i in range(3)]
    if comm.rank == 0:
        for path, part in zip(paths, np.array_split(rng.permutation(xyz), 3)):
            np.save(path, part)
    comm.Barrier()
    parallel = os.path.join(shared_dir, "noisy.h5")
    meta = ingest(paths, parallel, comm=comm, batch=5_000)
    assert meta.z_outliers == (15, 15)
    assert meta.surface_z == (ground[:, 2].min(), ground[:, 2].max())
    alone = os.path.join(shared_dir, "noisy-alone.h5")
    if comm.rank == 0:
        ingest(paths, alone, comm=MPI.COMM_SELF)
        assert_same_store(parallel, alone)
    comm.Barrier()
