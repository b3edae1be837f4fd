"""The point spacing (spacing.py) and the duplicate filter: robust to exact and near duplicates
and to uneven density, equal to the nearest-neighbour spacing on clean samplings."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from synthetic import with_duplicates

from mpirecon.geometry.spacing import (
    cloud_spacing,
    near_duplicates,
    patch_blocks,
    sampling_scale,
    spacing_of_patches,
)
from mpirecon.store.filters import merge_duplicates
from mpirecon.store.ingest import ingest
from mpirecon.store.inputs import PointCloud
from mpirecon.store.reader import sample_spacing


def random_plane(n=40_000, size=200.0, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, size, n), rng.uniform(0, size, n),
                            rng.normal(0, 0.02, n)])


def median_nn(xyz):
    dist, _ = cKDTree(xyz).query(xyz, k=2)
    return float(np.median(dist[:, 1]))


def test_a_random_sampling_gives_its_median_nearest_neighbour_distance():
    xyz = random_plane()
    for dims in (2, 3):
        assert cloud_spacing(xyz, dims) == pytest.approx(median_nn(xyz[:, :dims]), rel=0.05)


def test_a_regular_grid_gives_its_step():
    gx, gy = np.meshgrid(np.arange(0, 100, 0.5), np.arange(0, 80, 0.5))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    assert cloud_spacing(xy) == pytest.approx(0.5, rel=0.02)
    jittered = xy + np.random.default_rng(1).normal(0, 0.02, xy.shape)
    assert cloud_spacing(jittered) == pytest.approx(0.5, rel=0.1)


# (kind, share): the duplicates of issue 18, on a survey sampled at about 1 m
DUPLICATES = [(kind, share) for kind in ("exact", "near", "z") for share in (0.05, 0.5)]


@pytest.mark.parametrize("kind,share", DUPLICATES)
def test_duplicates_do_not_change_the_spacing(kind, share):
    clean = random_plane(n=20_000, size=150.0)  # about one point per square metre
    dirty = with_duplicates(clean, share, kind)
    for dims in (2, 3):
        reference = cloud_spacing(clean, dims)
        assert cloud_spacing(dirty, dims) == pytest.approx(reference, rel=0.03), dims
    # what the nearest neighbours alone say of the same points: near-duplicates swamp them
    if kind != "exact" and share == 0.5:
        assert median_nn(dirty[:, :2]) < 0.05 * reference


def test_points_stacked_in_height_count_once_in_the_x_y_spacing():
    clean = random_plane(n=20_000, size=150.0)
    walls = clean[::2].copy()
    walls[:, 2] += np.random.default_rng(3).uniform(1, 10, len(walls))  # same x-y, higher
    assert cloud_spacing(np.vstack([clean, walls])) == pytest.approx(cloud_spacing(clean),
                                                                     rel=0.03)


def test_scan_lines_give_the_gap_between_the_lines():
    # dense along each line (0.25 m), sparse across (1.5 m): the nearest neighbour is the
    # along-line step; a trim must bridge the lines, and four spacings do
    x, y = np.meshgrid(np.arange(0, 100, 0.25), np.arange(0, 100, 1.5))
    xy = np.column_stack([x.ravel(), y.ravel()])
    xy += np.random.default_rng(2).normal(0, 0.02, xy.shape)
    assert median_nn(xy) < 0.3
    assert 4 * cloud_spacing(xy) > 1.5


def test_sparse_parts_count_by_their_area(tmp_path):
    # a sixteenth of the area 64 times denser: 80% of the points; the spacing is the sparse
    # rest's (the points' median would be the dense corner's)
    rng = np.random.default_rng(4)
    dense = np.column_stack([rng.uniform(0, 50, 40_000), rng.uniform(0, 50, 40_000)])
    sparse = np.column_stack([rng.uniform(0, 200, 10_000), rng.uniform(0, 200, 10_000)])
    sparse = sparse[(sparse[:, 0] > 50) | (sparse[:, 1] > 50)]
    xy = np.vstack([dense, sparse])
    xyz = np.column_stack([xy + [770000, 6e6], np.zeros(len(xy))])
    np.save(tmp_path / "u.npy", xyz)
    meta = ingest([str(tmp_path / "u.npy")], str(tmp_path / "u.h5"))
    assert sample_spacing(meta) == pytest.approx(median_nn(sparse), rel=0.15)
    assert median_nn(xy) < 0.5 * median_nn(sparse)


def test_no_surface_no_spacing():
    line = np.column_stack([np.linspace(0, 100, 5000), np.zeros(5000)])
    assert np.isnan(sampling_scale(line))
    assert cloud_spacing(line) == 0.0
    assert cloud_spacing(np.zeros((1000, 3))) == 0.0
    assert spacing_of_patches([], 2) == 0.0


def test_patches_hold_enough_points_and_spread_over_the_occupied_cells():
    counts = np.zeros((40, 60), dtype=np.int64)
    counts[5:35, 10:50] = 10
    blocks = patch_blocks(counts, patches=8, points=500)
    assert len(blocks) == 8
    for x0, x1, y0, y1 in blocks:
        assert counts[y0:y1, x0:x1].sum() >= 500
    centres_y = [(y0 + y1) / 2 for _, _, y0, y1 in blocks]
    assert min(centres_y) < 12 and max(centres_y) > 28  # first and last occupied rows


def test_duplicates_found_do_not_depend_on_the_order_of_the_points():
    xyz = with_duplicates(random_plane(n=5000, size=70.0), 0.3, "near")
    order = np.random.default_rng(5).permutation(len(xyz))
    kept = {tuple(p) for p in xyz[~near_duplicates(xyz, 0.1)]}
    kept_permuted = {tuple(p) for p in xyz[order][~near_duplicates(xyz[order], 0.1)]}
    assert kept == kept_permuted
    assert abs(len(xyz) - len(kept) - 0.3 * len(xyz)) < 0.02 * len(xyz)


def test_merge_duplicates_keeps_input_points_with_their_attributes():
    xyz = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.005, 0, 0], [1.0, 0, 0], [1.0, 0.5, 0]])
    cloud = PointCloud(xyz, classification=np.array([1, 2, 3, 4, 5], dtype=np.uint8))
    thinned, dropped = merge_duplicates(cloud, 0.01)
    assert dropped.tolist() == [False, True, True, False, False] and len(thinned) == 3
    assert thinned.classification.tolist() == [1, 4, 5]
    same, none = merge_duplicates(cloud, 0.0)
    assert not none.any() and same is cloud
