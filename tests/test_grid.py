import numpy as np
import pytest

from mpirecon.errors import ConfigError
from mpirecon.grid import Box, assign_chunks, bounding_box, make_grid, parse_grid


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
