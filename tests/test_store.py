import h5py
import numpy as np
import pytest

from mpirecon.errors import InputError, StoreError
from mpirecon.geometry.grid import Box, make_grid
from mpirecon.store.format import FORMAT_VERSION, read_meta
from mpirecon.store.ingest import ingest
from mpirecon.store.inputs import read_points
from mpirecon.store.reader import StoreReader, sample_spacing


def test_montpellier_store_attributes(montpellier_store, montpellier_files):
    meta = read_meta(montpellier_store)
    raw = np.concatenate([read_points(f).xyz for f in montpellier_files])
    assert meta.point_count == len(raw) == 405_937
    assert meta.bbox == pytest.approx(tuple(raw.min(0)) + tuple(raw.max(0)))
    assert "Lambert-93" in meta.crs
    assert {"classification", "intensity", "rgb"} <= set(meta.attributes)
    assert len(meta.sources) == 6
    with h5py.File(montpellier_store) as f:
        assert f.attrs["format_version"] == FORMAT_VERSION
        assert f["points/xyz"].dtype == np.float64
        off = f["index/cell_offsets"][...]
    assert off[0] == 0 and off[-1] == meta.point_count and np.all(np.diff(off) >= 0)


def test_read_box_returns_exactly_the_points_inside(montpellier_store, montpellier_files):
    raw = np.concatenate([read_points(f).xyz for f in montpellier_files])
    meta = read_meta(montpellier_store)
    box = Box(770523.3, 6277511.7, 770601.9, 6277580.05)
    with StoreReader(meta) as reader:
        got = reader.read_box(box).xyz
        read_bytes = reader.bytes_read
    expect = raw[box.contains(raw[:, 0], raw[:, 1])]
    assert len(got) == len(expect) > 0
    key = lambda a: a[np.lexsort(a.T[::-1])]  # noqa: E731
    np.testing.assert_array_equal(key(got), key(expect))  # bit-exact float64
    # only the cells under the box were read (xyz + three attributes, 8*3+2+1+6 bytes a point)
    assert read_bytes < 0.6 * meta.point_count * 33


def test_adjacent_core_boxes_partition_the_store(montpellier_store):
    meta = read_meta(montpellier_store)
    with StoreReader(meta) as reader:
        counts = [len(reader.read_box(c.core)) for c in make_grid(meta.bbox_xy, 3, 3, 0.05)]
    assert sum(counts) == meta.point_count


def test_attributes_and_precision_survive(tmp_path):
    rng = np.random.default_rng(1)
    xyz = np.column_stack([770500 + rng.uniform(0, 50, 500), 6277500 + rng.uniform(0, 50, 500),
                           rng.uniform(20, 40, 500)])
    rgb = rng.integers(0, 256, (500, 3))
    normals = rng.normal(size=(500, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    np.save(tmp_path / "c.npy", np.column_stack([xyz, rgb, normals]))
    meta = ingest([str(tmp_path / "c.npy")], str(tmp_path / "s.h5"))
    assert set(meta.attributes) == {"rgb", "normal"} and meta.rgb_max <= 255
    with StoreReader(read_meta(str(tmp_path / "s.h5"))) as reader:
        b = meta.bbox
        cloud = reader.read_box(Box(b[0], b[1], b[3], b[4], closed_x=True, closed_y=True))
    order = np.lexsort(cloud.xyz.T[::-1])
    ref = np.lexsort(xyz.T[::-1])
    np.testing.assert_array_equal(cloud.xyz[order], xyz[ref])
    np.testing.assert_array_equal(cloud.rgb[order], rgb[ref])
    np.testing.assert_allclose(cloud.normal[order], normals[ref], atol=1e-6)


def test_xyz_text_and_ply_inputs(tmp_path):
    xyz = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.5], [0.0, 1.0, 2.0], [1.0, 1.0, 2.5]])
    np.savetxt(tmp_path / "p.xyz", xyz)
    ply = tmp_path / "p.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n"
                   "property float y\nproperty float z\nend_header\n"
                   + "".join(f"{a} {b} {c}\n" for a, b, c in xyz))
    meta = ingest([str(tmp_path / "p.xyz"), str(ply)], str(tmp_path / "s.h5"))
    assert meta.point_count == 8


def test_non_finite_points_are_dropped(tmp_path):
    xyz = np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 1.0], [1.0, np.inf, 0.0], [1.0, 1.0, 1.0]])
    np.save(tmp_path / "c.npy", xyz)
    meta = ingest([str(tmp_path / "c.npy")], str(tmp_path / "s.h5"))
    assert meta.point_count == 2 and meta.sources[0]["dropped_non_finite"] == 2


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        ingest([str(tmp_path / "missing.laz")], str(tmp_path / "s.h5"))
    (tmp_path / "a.foo").write_text("1 2 3\n")
    with pytest.raises(InputError, match="unsupported format"):
        ingest([str(tmp_path / "a.foo")], str(tmp_path / "s.h5"))
    (tmp_path / "empty.xyz").write_text("")
    with pytest.raises(InputError, match="no points"):
        ingest([str(tmp_path / "empty.xyz")], str(tmp_path / "s.h5"))
    (tmp_path / "bad.laz").write_bytes(b"LASF" + b"\0" * 50)
    with pytest.raises(InputError, match="bad.laz"):
        ingest([str(tmp_path / "bad.laz")], str(tmp_path / "s.h5"))
    assert not (tmp_path / "s.h5").exists()


def _store_copy(src, dst, mutate):
    import shutil
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        mutate(f)
    return str(dst)


@pytest.mark.parametrize("mutate,match", [
    (lambda f: f.__delitem__("index/cell_offsets"), "no cell index"),
    (lambda f: f.__delitem__("points/xyz"), "no /points/xyz"),
    (lambda f: f.attrs.__setitem__("format_version", 99), "version 99"),
    (lambda f: f.attrs.__delitem__("bbox"), "missing attributes bbox"),
])
def test_broken_stores_are_refused(montpellier_store, tmp_path, mutate, match):
    path = _store_copy(montpellier_store, tmp_path / "broken.h5", mutate)
    with pytest.raises(StoreError, match=match):
        read_meta(path)


def test_not_hdf5_is_refused(tmp_path):
    (tmp_path / "x.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(StoreError, match="not a readable HDF5"):
        read_meta(str(tmp_path / "x.h5"))


def test_sampled_spacing_of_a_regular_grid(tmp_path):
    gx, gy = np.meshgrid(np.arange(0, 100, 0.5), np.arange(0, 80, 0.5))
    xyz = np.column_stack([gx.ravel() + 770000, gy.ravel() + 6e6, np.zeros(gx.size)])
    np.save(tmp_path / "g.npy", xyz)
    meta = ingest([str(tmp_path / "g.npy")], str(tmp_path / "s.h5"))
    assert sample_spacing(meta) == pytest.approx(0.5, rel=1e-6)


def test_a_directory_of_tiles_is_ingested_as_its_point_files(tmp_path):
    rng = np.random.default_rng(5)
    tiles = tmp_path / "tiles"
    (tiles / "east").mkdir(parents=True)
    a, b = rng.random((300, 3)) * 10, rng.random((200, 3)) * 10 + [10, 0, 0]
    np.savetxt(tiles / "west.xyz", a)
    np.save(tiles / "east" / "b.npy", b)
    (tiles / "README.md").write_text("not points: left out\n")
    meta = ingest([str(tiles)], str(tmp_path / "dir.h5"))
    same = ingest([str(tiles / "east" / "b.npy"), str(tiles / "west.xyz")],
                  str(tmp_path / "files.h5"))
    assert meta.point_count == same.point_count == 500
    with h5py.File(tmp_path / "dir.h5") as f, h5py.File(tmp_path / "files.h5") as g:
        assert np.array_equal(f["points/xyz"][:], g["points/xyz"][:])
    (tmp_path / "nothing").mkdir()
    with pytest.raises(InputError, match="a directory without point files"):
        ingest([str(tmp_path / "nothing")], str(tmp_path / "none.h5"))
    assert not (tmp_path / "none.h5").exists()


DECODE_AND_COUNT = """
import os, sys
from mpirecon.store import inputs
inputs.set_decoder_threads(None if sys.argv[1] == "none" else int(sys.argv[1]))
before = len(os.listdir("/proc/self/task"))
inputs.read_points(sys.argv[2])
print(len(os.listdir("/proc/self/task")) - before)
"""


@pytest.mark.parametrize("threads", [1, 3])
def test_the_laz_decoder_takes_the_ranks_threads_not_every_core(threads):
    # each in a fresh interpreter: lazrs's thread pool is made once per process
    import os
    import subprocess
    import sys

    laz = os.path.join(os.path.dirname(__file__), "data", "autzen_trim.laz")
    env = {k: v for k, v in os.environ.items() if k != "RAYON_NUM_THREADS"}

    def new_threads(setting):
        out = subprocess.run([sys.executable, "-c", DECODE_AND_COUNT, setting, laz], env=env,
                             capture_output=True, text=True, check=True, timeout=120)
        return int(out.stdout.split()[-1])

    # one thread: the serial decoder, no pool at all; more: a pool of that size (laspy's own
    # choice is a pool of every core, in every rank)
    assert new_threads(str(threads)) == (0 if threads == 1 else threads)
    assert new_threads("none") >= 1  # as many as Rust counts cores (cgroup quotas included)


def test_ingest_says_how_far_each_pass_has_got(tmp_path):
    import glob
    import os
    import subprocess
    import sys

    from conftest import mpi_env

    tiles = sorted(glob.glob(os.path.join(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))), "examples", "data", "montpellier", "*.laz")))[:2]
    env = {**mpi_env(), "MPIRECON_PROGRESS_SECONDS": "0"}  # every batch, not every 10 s
    proc = subprocess.run([sys.executable, "-m", "mpirecon", "ingest", *tiles, "-o",
                           str(tmp_path / "s.h5"), "--batch", "20000"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for what in ("pass 2 of 3 (counting)", "pass 3 of 3 (sorting and writing)"):
        lines = [line for line in proc.stderr.splitlines() if what in line]
        assert len(lines) > 3, proc.stderr[-2000:]  # several batches, each said
        assert lines[-1].endswith("(done)") and ": 100% of its" in lines[-1]
