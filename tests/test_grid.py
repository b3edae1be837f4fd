import numpy as np
import pytest

from mpirecon.errors import ConfigError
from mpirecon.geometry.grid import Box, assign_chunks, bounding_box, make_grid, parse_grid


def test_parse_grid():
    assert parse_grid("3x2") == (3, 2)
    assert parse_grid(" 4X1 ") == (4, 1)
    for bad in ("0x3", "3x0", "3", "axb", "3x2x1", "-1x2", ""):
        with pytest.raises(ConfigError):
            parse_grid(bad)


def test_bounding_box_of_points_and_of_nothing():
    xyz = np.array([[1.0, 5.0, -2.0], [3.0, 2.0, 7.0]])
    assert bounding_box(xyz).tolist() == [1.0, 2.0, -2.0, 3.0, 5.0, 7.0]
    empty = bounding_box(np.zeros((0, 3)))
    assert np.all(empty[:3] == np.inf) and np.all(empty[3:] == -np.inf)


@pytest.mark.parametrize("nx,ny", [(1, 1), (2, 2), (3, 3), (4, 1), (5, 3)])
def test_core_boxes_partition_every_point_once(nx, ny):
    rng = np.random.default_rng(nx * 10 + ny)
    bbox = (770500.0, 6277500.0, 770650.0, 6277600.0)
    x = rng.uniform(bbox[0], bbox[2], 20000)
    y = rng.uniform(bbox[1], bbox[3], 20000)
    # points exactly on every grid line crossing, the borders included
    gx, gy = np.meshgrid(np.linspace(bbox[0], bbox[2], nx + 1),
                         np.linspace(bbox[1], bbox[3], ny + 1))
    x = np.concatenate([x, gx.ravel()])
    y = np.concatenate([y, gy.ravel()])
    chunks = make_grid(bbox, nx, ny, 0.05)
    assert [c.id for c in chunks] == list(range(nx * ny))
    hits = sum(c.core.contains(x, y).astype(int) for c in chunks)
    assert np.all(hits == 1)


def test_padded_boxes_grow_by_the_overlap_fraction():
    chunks = make_grid((0.0, 0.0, 100.0, 50.0), 2, 1, 0.05)
    c0 = chunks[0]
    assert c0.core.as_list() == [0.0, 0.0, 50.0, 50.0]
    assert c0.padded.as_list() == pytest.approx([-2.5, -2.5, 52.5, 52.5])
    assert c0.padded.overlaps(chunks[1].core)   # reads past the seam into its neighbour
    assert not chunks[0].core.overlaps(chunks[1].core)


@pytest.mark.parametrize("overlap", [-0.01, 0.51, float("nan")])
def test_overlap_out_of_range_is_refused(overlap):
    with pytest.raises(ConfigError):
        make_grid((0, 0, 1, 1), 1, 1, overlap)


def test_box_rejects_inverted_extent():
    with pytest.raises(ConfigError):
        Box(1.0, 0.0, 0.0, 1.0)


def test_assignment_covers_each_chunk_once_and_balances():
    costs = [100, 90, 80, 10, 10, 10, 5, 5]
    owners = assign_chunks(costs, 3)
    assert len(owners) == len(costs) and set(owners) <= {0, 1, 2}
    loads = [sum(c for c, o in zip(costs, owners) if o == r) for r in range(3)]
    assert max(loads) <= 110  # LPT: 100+5+5, 90+10, 80+10+10
    assert assign_chunks(costs, 3) == owners  # deterministic
    assert assign_chunks([1, 1], 4) == [0, 1]  # fewer chunks than ranks is allowed


def _counts_of(x, y, cell, shape):
    ix = np.clip((x / cell).astype(int), 0, shape[0] - 1)
    iy = np.clip((y / cell).astype(int), 0, shape[1] - 1)
    counts = np.zeros((shape[1], shape[0]), dtype=np.int64)
    np.add.at(counts, (iy, ix), 1)
    return counts


def _chunk_counts(chunks, x, y):
    return np.array([c.core.contains(x, y).sum() for c in chunks])


def test_balanced_split_gives_equal_chunks_on_skewed_data():
    """Density falling off exponentially in x and as a normal bump in y (a city centre
    towards one side): uniform chunks differ tenfold, balanced ones by under 10%."""
    from mpirecon.geometry.grid import balanced_lines

    rng = np.random.default_rng(0)
    n, size, cell = 400_000, 1000.0, 2.0
    x = np.clip(rng.exponential(150.0, n), 0, size - 1e-9)
    y = np.clip(rng.normal(400.0, 120.0, n), 0, size - 1e-9)
    x[:2], y[:2] = (0.0, size), (0.0, size)  # the box
    bbox = (0.0, 0.0, size, size)
    counts = _counts_of(x, y, cell, (500, 500))
    for nx, ny in ((4, 4), (6, 3), (1, 5)):
        lines = balanced_lines(counts, (0.0, 0.0), cell, bbox, nx, ny)
        assert lines[0][0] == 0.0 and lines[0][-1] == size and np.all(np.diff(lines[0]) > 0)
        balanced = _chunk_counts(make_grid(bbox, nx, ny, 0.05, lines), x, y)
        uniform = _chunk_counts(make_grid(bbox, nx, ny, 0.05), x, y)
        assert balanced.sum() == n
        assert balanced.max() / balanced.mean() < 1.10 and balanced.min() / balanced.mean() > 0.9
        assert uniform.max() / max(uniform.min(), 1) > 5


def test_balanced_split_of_empty_stretches_and_one_dense_district():
    from mpirecon.geometry.grid import balanced_lines

    counts = np.zeros((10, 10), dtype=np.int64)
    counts[7, 8] = 1000  # every point in one cell
    xs, ys = balanced_lines(counts, (0.0, 0.0), 1.0, (0.0, 0.0, 10.0, 10.0), 4, 4)
    assert ys.shape == (4, 5)  # each column's own rows
    for line in [xs, *ys]:  # all the cuts crowd into that cell, every chunk still has a width
        assert line[0] == 0.0 and line[-1] == 10.0 and np.all(np.diff(line) > 0)
    assert 8.0 <= xs[1] < xs[3] <= 9.0
    assert np.all((ys[:, 1:4] >= 7.0) & (ys[:, 1:4] <= 8.0))
    # nothing at all: evenly spaced
    empty = balanced_lines(np.zeros((4, 4)), (0.0, 0.0), 1.0, (0.0, 0.0, 4.0, 4.0), 2, 2)
    assert list(empty[0]) == [0.0, 2.0, 4.0] and empty[1].tolist() == [[0.0, 2.0, 4.0]] * 2


def test_kd_split_equalises_a_density_that_rows_and_columns_cannot():
    """One dense district in a corner over a sparse city (not a product of an x and a y
    profile): lines shared by whole rows and columns leave the district's chunks far heavier;
    the k-d split (each column cut at its own quantiles) gives every chunk the same share."""
    from mpirecon.geometry.grid import balanced_lines, column_lines, interior_seams

    rng = np.random.default_rng(1)
    n, size, cell = 300_000, 1000.0, 2.0
    dense = rng.normal([200.0, 800.0], 60.0, (n // 2, 2))
    sparse = rng.uniform(0, size, (n - n // 2, 2))
    x, y = np.clip(np.concatenate([dense, sparse]), 0, size - 1e-9).T
    bbox = (0.0, 0.0, size, size)
    counts = _counts_of(x, y, cell, (500, 500))
    for nx, ny in ((4, 4), (3, 5)):
        xs, ys = balanced_lines(counts, (0.0, 0.0), cell, bbox, nx, ny)
        kd = _chunk_counts(make_grid(bbox, nx, ny, 0.05, (xs, ys)), x, y)
        assert kd.sum() == n
        assert kd.max() / kd.mean() < 1.10 and kd.min() / kd.mean() > 0.9, kd
        # the same columns with one set of rows for all (the first column's) do not balance
        shared_rows = (xs, column_lines(ys, 0))
        rect = _chunk_counts(make_grid(bbox, nx, ny, 0.05, shared_rows), x, y)
        assert rect.max() / rect.mean() > 1.5
        # every chunk's core box tiles the extent; the seams: nx - 1 column lines, each column
        # its own ny - 1 row lines
        seams = interior_seams((xs, ys))
        assert (seams[:, 0] == 0).sum() == nx - 1 and (seams[:, 0] == 1).sum() == nx * (ny - 1)
