"""The load balance's weights (poissonrecon/weights.py, solver patch level 7): each partition's
surface cells, in points, from the store's cell index."""

import numpy as np
import pytest

from mpirecon.planning import costmodel
from mpirecon.poissonrecon.weights import (
    POINTS_PER_SURFACE_CELL,
    balance_weights,
    partition_surface_cells,
    write_weights,
)
from mpirecon.store.format import read_cell_offsets, read_meta, run_cell_counts
from mpirecon.surface.lattice import Lattice


def test_a_surface_cell_weighs_about_what_the_client_model_says():
    """The weights are the level-7 client model's cost of a surface cell against a point (the
    ratio the balance was measured with: slabs' surface within 1.06x of the mean); level 8's
    refitted model puts it 16% higher, which moves the cuts and is not measured yet. The two
    are held within 20%."""
    assert POINTS_PER_SURFACE_CELL == pytest.approx(1011.7 / 381.5, rel=1e-9)
    model = costmodel.CLIENT_PER_SURFACE_CELL / costmodel.CLIENT_PER_POINT
    assert abs(model / POINTS_PER_SURFACE_CELL - 1) < 0.2


def test_each_partition_gets_the_covered_area_inside_it():
    counts = np.ones((10, 20), dtype=np.int64)  # 20 m along x, 10 m along y, 1 m cells
    counts[:, 5] = 0                             # a bare column: x in [5, 6)
    lattice = Lattice((-6.0, -6.0, 0.0), 0.5, 6)  # a cube of 32 m from -6
    cells = partition_surface_cells(counts, (0.0, 0.0), 1.0, lattice, 3, 0, 0.5)
    # partitions of 4 m from x = -6: [-2, 2) holds 2 m of the data, [2, 6) 3 m (one bare), ...
    assert cells == pytest.approx(np.array([0, 20, 30, 40, 40, 40, 20, 0]) / 0.25)
    along_y = partition_surface_cells(counts, (0.0, 0.0), 1.0, lattice, 3, 1, 0.5)
    assert along_y == pytest.approx(np.array([0, 38, 76, 76, 0, 0, 0, 0]) / 0.25)
    assert cells.sum() == pytest.approx(along_y.sum())


def test_the_weights_of_a_store_add_up_to_its_surface(montpellier_store, tmp_path):
    meta = read_meta(montpellier_store)
    counts = run_cell_counts(meta, read_cell_offsets(meta))
    b = meta.bbox
    lattice = Lattice((b[0] - 10.0, b[1] - 10.0, b[2]), 0.25, 10)  # 256 m: the whole block
    cells = partition_surface_cells(counts, meta.cell_origin, meta.cell_size, lattice, 6, 0,
                                    0.25)
    covered = np.count_nonzero(counts) * meta.cell_size ** 2
    assert cells.sum() == pytest.approx(covered / 0.25 ** 2)
    step = lattice.side / 64
    first = int((b[0] - lattice.corner[0]) // step)
    assert np.all(cells[:first] == 0) and cells[first + 1:first + 5].min() > 0
    weights = balance_weights(cells)
    assert weights.dtype == np.int64
    assert weights.sum() == pytest.approx(POINTS_PER_SURFACE_CELL * cells.sum(), abs=64)
    path = str(tmp_path / "weights.txt")
    write_weights(path, weights)
    assert np.array_equal(np.loadtxt(path, dtype=np.int64), weights)
