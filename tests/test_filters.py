"""Read-time filters: classes, returns, decimation, and the --bbox extent; then a filtered run
end to end under mpirun -n 2."""

import json

import numpy as np
import pytest
from conftest import run_mpirecon

from mpirecon.config import PointFilter
from mpirecon.errors import ConfigError, InputError
from mpirecon.output.read import read_mesh
from mpirecon.store.filters import apply_filters, clip_extent
from mpirecon.store.inputs import PointCloud


def cloud(n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    return PointCloud(xyz=rng.uniform(0, 10, (n, 3)),
                      classification=rng.choice(np.array([2, 6, 7, 18], np.uint8), n),
                      intensity=np.arange(n, dtype=np.uint16))


def test_class_filters():
    c = cloud()
    kept = apply_filters(c, PointFilter(keep_classes=(2, 6)), (0, 0, 0))
    assert set(np.unique(kept.classification)) == {2, 6}
    dropped = apply_filters(c, PointFilter(drop_classes=(7, 18)), (0, 0, 0))
    np.testing.assert_array_equal(kept.xyz, dropped.xyz)  # the same points, in order
    assert len(kept) == int(np.isin(c.classification, [2, 6]).sum())
    with pytest.raises(InputError, match="no classification"):
        apply_filters(PointCloud(xyz=c.xyz), PointFilter(drop_classes=(7,)), (0, 0, 0))


def test_returns_filters_follow_pdals_names():
    # pulses of 1, 2 and 3 returns: (return number, number of returns) of each point
    pairs = np.array([(1, 1), (1, 2), (2, 2), (1, 3), (2, 3), (3, 3)], dtype=np.uint8)
    c = PointCloud(xyz=np.arange(18, dtype=np.float64).reshape(6, 3),
                   return_number=pairs[:, 0].copy(), number_of_returns=pairs[:, 1].copy())

    def kept(*returns):
        out = apply_filters(c, PointFilter(returns=returns), (0, 0, 0))
        return [tuple(p) for p in zip(out.return_number, out.number_of_returns)]

    assert kept("first") == [(1, 2), (1, 3)]
    assert kept("last") == [(2, 2), (3, 3)]
    assert kept("intermediate") == [(2, 3)]
    assert kept("only") == [(1, 1)]
    assert kept("last", "only") == [(1, 1), (2, 2), (3, 3)]  # the ground under trees
    with pytest.raises(InputError, match="no return numbers"):
        apply_filters(PointCloud(xyz=c.xyz, return_number=c.return_number),
                      PointFilter(returns=("last",)), (0, 0, 0))
    with pytest.raises(ConfigError, match="returns must be some of"):
        PointFilter(returns=("second",)).validate()


def test_a_las_store_keeps_the_number_of_returns(tmp_path):
    import glob
    import os

    from mpirecon.store.ingest import ingest
    from mpirecon.store.reader import StoreReader

    tile = sorted(glob.glob(os.path.join(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))), "examples", "data", "montpellier", "*.laz")))[0]
    meta = ingest([tile], str(tmp_path / "s.h5"))
    assert "number_of_returns" in meta.attributes
    from mpirecon.geometry.grid import Box

    reader = StoreReader(meta)
    try:
        whole = reader.read_box(Box(*meta.bbox_xy, closed_x=True, closed_y=True))
    finally:
        reader.close()
    assert whole.number_of_returns.max() > 1  # trees: pulses of several returns
    last = apply_filters(whole, PointFilter(returns=("last", "only")), (0, 0, 0))
    first = apply_filters(whole, PointFilter(returns=("first", "only")), (0, 0, 0))
    assert len(last) < len(whole) and len(first) < len(whole)
    assert (last.return_number == last.number_of_returns).all()


def test_voxel_decimation_keeps_the_same_points_in_overlapping_reads():
    c = cloud(50_000)
    flt = PointFilter(voxel=1.0)
    whole = apply_filters(c, flt, (0, 0, 0))
    assert 900 <= len(whole) <= 1000  # about one point per 1 m voxel of a 10 m cube
    # a chunk reading only x < 5.5 keeps exactly the whole read's points there
    part = c.xyz[:, 0] < 5.5
    sub = PointCloud(xyz=c.xyz[part], intensity=c.intensity[part],
                     classification=c.classification[part])
    mine = apply_filters(sub, flt, (0, 0, 0))
    left = whole.xyz[:, 0] < 5.0
    np.testing.assert_array_equal(mine.xyz[mine.xyz[:, 0] < 5.0], whole.xyz[left])
    assert np.isin(whole.intensity, c.intensity).all()  # input points, attributes kept


def test_bbox_extent_and_bad_filters():
    assert clip_extent((0, 0, 10, 10), PointFilter(bbox=(2, -5, 4, 3))) == (2, 0, 4, 3)
    with pytest.raises(InputError, match="does not overlap"):
        clip_extent((0, 0, 10, 10), PointFilter(bbox=(20, 20, 30, 30)))
    for bad in (PointFilter(bbox=(5, 0, 1, 1)), PointFilter(voxel=0.0),
                PointFilter(keep_classes=(300,))):
        with pytest.raises(ConfigError):
            bad.validate()


@pytest.mark.slow
def test_filtered_run_end_to_end(montpellier_store, tmp_path):
    mesh, report = str(tmp_path / "f.ply"), str(tmp_path / "f.json")
    box = (770520.0, 6277520.0, 770600.0, 6277580.0)
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--grid", "2x2",
                         "--depth", "8", "--threads", "1", "--report", report,
                         "--bbox", ",".join(map(str, box)), "--keep-classes", "2,6",
                         "--voxel", "0.3"], n=2, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.load(open(report))
    assert r["resolved"]["extent_xy"] == list(box)
    assert 20_000 < r["totals"]["points"] < 100_000  # ground + buildings, decimated, in the box
    m = read_mesh(mesh)
    assert m.n_triangles > 10_000
    assert (m.vertices[:, 0] >= box[0]).all() and (m.vertices[:, 0] <= box[2]).all()
    assert (m.vertices[:, 1] >= box[1]).all() and (m.vertices[:, 1] <= box[3]).all()
