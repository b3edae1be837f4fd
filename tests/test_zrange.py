"""The z range of a store's surfaces (store/zrange.py), found at ingest: points isolated far
above or below every surface are counted and left beyond it; the points of any surface,
however sparse, tall or thin, stay inside; the rule reads the same in feet as in metres. And
the local spacing it follows (geometry/density.py)."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import survey

from mpirecon.geometry.density import local_spacing
from mpirecon.store.format import read_meta
from mpirecon.store.ingest import ingest

FEET = 1 / 0.3048


def surface_of(tmp_path, xyz, name="s"):
    np.save(tmp_path / f"{name}.npy", xyz)
    ingest([str(tmp_path / f"{name}.npy")], str(tmp_path / f"{name}.h5"))
    meta = read_meta(str(tmp_path / f"{name}.h5"))
    return meta.surface_z, meta.z_outliers


def outliers(xyz, above=20, below=5, up=3000.0, down=500.0, seed=3):
    """Copies of random points of ``xyz`` far above (birds, multipath) and below."""
    rng = np.random.default_rng(seed)
    high = xyz[rng.choice(len(xyz), above, replace=False)] + [0, 0, up]
    low = xyz[rng.choice(len(xyz), below, replace=False)] - [0, 0, down]
    return np.vstack([xyz, high, low])


def test_local_spacing_follows_each_regions_own_density():
    counts = np.zeros((64, 256))
    counts[:, :32] = 100       # cells of 1 x 1: 100 points each, a spacing of 0.1
    counts[::10, 32::10] = 1   # a point every 100 cells: a spacing of 10
    s = local_spacing(counts, 1.0)
    assert s[32, 10] == pytest.approx(0.1, rel=0.3)
    assert s[32, 200] == pytest.approx(10.0, rel=0.3)  # far from the dense region
    assert np.isinf(local_spacing(np.zeros((4, 4)), 1.0)).all()


def test_outliers_far_above_and_below_are_counted_and_left_beyond(tmp_path):
    xyz = survey()
    (lo, hi), (below, above) = surface_of(tmp_path, outliers(xyz))
    assert (below, above) == (5, 20)
    assert (lo, hi) == (xyz[:, 2].min(), xyz[:, 2].max())


def test_the_same_in_feet(tmp_path):
    xyz = outliers(survey()) * FEET
    (lo, hi), counts = surface_of(tmp_path, xyz)
    assert counts == (5, 20)
    assert hi < 30 * FEET


def test_a_clean_survey_keeps_its_whole_range(tmp_path):
    xyz = survey()
    (lo, hi), counts = surface_of(tmp_path, xyz)
    assert counts == (0, 0) and (lo, hi) == (xyz[:, 2].min(), xyz[:, 2].max())


def test_a_region_a_thousand_times_sparser_on_a_hill_stays(tmp_path):
    dense = survey(density=10.0)
    dense = dense[dense[:, 0] >= 50.0]
    rng = np.random.default_rng(5)
    n = rng.poisson(0.01 * 50 * 110)  # 0.01 points per m^2, on a hill 40 m above the rest
    sparse = np.column_stack([rng.uniform(0, 50, n), rng.uniform(0, 110, n),
                              40 + rng.uniform(0, 5, n)])
    xyz = np.vstack([dense, sparse])
    (lo, hi), counts = surface_of(tmp_path, xyz)
    assert counts == (0, 0) and hi == xyz[:, 2].max()


def test_a_tall_thin_tower_without_walls_stays(tmp_path):
    xyz = survey()
    rng = np.random.default_rng(6)  # a 6 m x 6 m roof 200 m up, 1 point per m^2, no walls
    roof = np.column_stack([rng.uniform(100, 106, 36), rng.uniform(100, 106, 36),
                            np.full(36, 200.0)])
    (lo, hi), counts = surface_of(tmp_path, np.vstack([outliers(xyz), roof]))
    assert counts == (5, 20) and hi == 200.0


def test_a_few_points_keep_their_whole_range(tmp_path):
    xyz = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 5], [0.5, 0.5, 900.0]])
    (lo, hi), counts = surface_of(tmp_path, xyz)
    assert counts == (0, 0) and (lo, hi) == (0.0, 900.0)
