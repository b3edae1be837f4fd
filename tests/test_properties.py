"""Property-based tests (hypothesis) of the pure functions: whatever the box, grid and overlap,
core boxes cover every point exactly once; clipping, cropping, welding and the assignment never
produce out-of-range indices or degenerate triangles."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_mesh import grid_mesh
from test_weld import SEAMS_2X2, stitch

from mpirecon.geometry.arrays import count_distinct, distinct, sums_by_index
from mpirecon.geometry.clip import clip_to_box
from mpirecon.geometry.grid import Box, assign_chunks, assign_columns, make_grid
from mpirecon.geometry.mesh import Mesh, crop_to_box
from mpirecon.planning.costmodel import predict, rank_peaks

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

# boxes from a millionth of a unit to ten million units, anywhere up to 1e7 from the origin
corner = st.floats(-1e7, 1e7, allow_nan=False, allow_infinity=False)
extent = st.floats(1e-6, 1e7, allow_nan=False, allow_infinity=False)


def assert_valid_triangles(mesh: Mesh):
    t = mesh.triangles
    assert t.dtype.kind == "i" and t.ndim == 2 and t.shape[1] == 3
    if len(t):
        assert t.min() >= 0 and t.max() < mesh.n_vertices
        assert np.all((t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2]))


@SETTINGS
@given(x0=corner, y0=corner, w=extent, h=extent, nx=st.integers(1, 12),
       ny=st.integers(1, 12), overlap=st.floats(0, 0.5), seed=st.integers(0, 2**31))
def test_core_boxes_cover_every_point_exactly_once(x0, y0, w, h, nx, ny, overlap, seed):
    rng = np.random.default_rng(seed)
    x1, y1 = x0 + w, y0 + h
    xs = np.concatenate([rng.uniform(x0, x1, 300), [x0, x1, x0, x1]])
    ys = np.concatenate([rng.uniform(y0, y1, 300), [y0, y0, y1, y1]])
    xs, ys = np.clip(xs, x0, x1), np.clip(ys, y0, y1)  # rounding must not leave the box
    chunks = make_grid((x0, y0, x1, y1), nx, ny, overlap)
    hits = np.zeros(len(xs), dtype=int)
    for c in chunks:
        inside = c.core.contains(xs, ys)
        hits += inside
        assert np.all(c.padded.contains(xs[inside], ys[inside]))  # padded holds the core
    assert np.all(hits == 1)
    assert sorted(c.id for c in chunks) == list(range(nx * ny))


def jittered_grid(n, seed, size=10.0):
    rng = np.random.default_rng(seed)
    mesh = grid_mesh(n, size, origin=(-1.0, -1.0))
    step = size / n
    mesh.vertices[:, :2] += rng.uniform(-0.3, 0.3, (mesh.n_vertices, 2)) * step
    mesh.vertices[:, 2] = rng.normal(0, 0.2, mesh.n_vertices)
    return mesh


boxes = st.tuples(st.floats(-2, 7), st.floats(-2, 7), st.floats(0.05, 6), st.floats(0.05, 6))


@SETTINGS
@given(n=st.integers(2, 20), seed=st.integers(0, 2**31), box=boxes,
       closed=st.tuples(st.booleans(), st.booleans()))
def test_clipping_and_cropping_keep_valid_non_degenerate_triangles(n, seed, box, closed):
    mesh = jittered_grid(n, seed)
    b = Box(box[0], box[1], box[0] + box[2], box[1] + box[3], *closed)
    clipped = clip_to_box(mesh, b)
    assert_valid_triangles(clipped)
    if clipped.n_triangles:
        v = clipped.vertices
        assert v[:, 0].min() >= b.xmin and v[:, 0].max() <= b.xmax
        assert v[:, 1].min() >= b.ymin and v[:, 1].max() <= b.ymax
        p = v[clipped.triangles]
        u, w = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
        area = 0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
        assert area.min() > 0
    assert_valid_triangles(crop_to_box(mesh, b))


@SETTINGS
@given(sizes=st.lists(st.integers(3, 14), min_size=4, max_size=4),
       seed=st.integers(0, 2**31), weld=st.sampled_from([0.0, 1e-9, 0.02, 0.1, 0.3]),
       tolerance=st.floats(0.1, 1.5))
def test_stitching_and_welding_give_valid_triangles(sizes, seed, weld, tolerance):
    chunks = make_grid((0.0, 0.0, 10.0, 10.0), 2, 2, 0.1)
    rng = np.random.default_rng(seed)
    parts = []
    for c, n in zip(chunks, sizes):
        m = grid_mesh(n, 12.0, origin=(-1.0, -1.0))
        m.vertices[:, 2] = rng.normal(0, 0.02) + 0.01 * c.id
        parts.append(clip_to_box(m, c.core))
    merged, layout, reps, _ = stitch(parts, chunks, SEAMS_2X2, tolerance, weld)
    assert_valid_triangles(merged)
    assert merged.n_vertices == layout.vertices
    assert all(a != b for a, b in reps.items())


@SETTINGS
@given(costs=st.lists(st.floats(0, 1e6), min_size=0, max_size=80),
       ranks=st.integers(1, 40))
def test_every_chunk_is_assigned_once_to_an_existing_rank(costs, ranks):
    owners = assign_chunks(costs, ranks)
    assert len(owners) == len(costs) and all(0 <= o < ranks for o in owners)
    # a list schedule's bound (Graham): makespan <= mean load + largest cost x (1 - 1/ranks)
    if costs:
        load = np.bincount(owners, weights=costs, minlength=ranks)
        bound = sum(costs) / ranks + max(costs) * (1 - 1 / ranks)
        assert load.max() <= bound * (1 + 1e-9) + 1e-9
    peaks = rank_peaks([predict(int(c), c, 1.0) for c in costs], owners, ranks)
    assert len(peaks) == ranks and all(p >= 0 for p in peaks)


@SETTINGS
@given(costs=st.lists(st.floats(0, 1e6), min_size=1, max_size=64), ranks=st.integers(1, 40),
       nx=st.integers(1, 8), axis=st.integers(0, 1))
def test_column_runs_are_contiguous_along_the_slabs_and_balanced(costs, ranks, nx, axis):
    # the distributed solve's owners: runs of the chunks in column order (row order where the
    # slabs follow y), about equal cost
    ny = -(-len(costs) // nx)
    chunks = make_grid((0.0, 0.0, 1.0, 1.0), nx, ny, 0.05)[:len(costs)]
    owners = assign_columns(chunks, costs, ranks, axis)
    assert len(owners) == len(costs) and all(0 <= o < ranks for o in owners)
    key = ((lambda c: (c.ix, c.iy)) if axis == 0 else (lambda c: (c.iy, c.ix)))
    in_order = [owners[i] for i in sorted(range(len(chunks)), key=lambda i: key(chunks[i]))]
    assert in_order == sorted(in_order)  # each rank one run, ranks in the slabs' order
    assert len(set(owners)) == min(ranks, len(costs))  # no rank idle while one has two
    if sum(costs) > 0:
        load = np.bincount(owners, weights=costs, minlength=ranks)
        assert load.max() <= sum(costs) / ranks + 2 * max(costs) + 1e-6


@SETTINGS
@given(st.lists(st.one_of(st.integers(-5, 5), st.integers(-2**62, 2**62)), max_size=300),
       st.integers(1, 4))
def test_distinct_values_are_numpys_unique(values, columns):
    keys = np.array(values[:len(values) // columns * columns], dtype=np.int64)
    keys = keys.reshape(-1, columns)  # any shape: flattened, as np.unique does
    want = np.unique(keys)
    got = distinct(keys)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    assert count_distinct(keys) == len(want)


@SETTINGS
@given(st.integers(0, 50), st.integers(0, 400), st.integers(1, 3), st.integers(0, 2**31))
def test_sums_by_index_are_numpys_add_at_bit_for_bit(n, rows, columns, seed):
    rng = np.random.default_rng(seed)
    if n == 0:
        rows = 0
    index = rng.integers(0, max(n, 1), rows)
    values = rng.normal(size=(rows, columns)) * 10.0 ** rng.integers(-8, 9, (rows, 1))
    want = np.zeros((n, columns))
    np.add.at(want, index, values)
    got = sums_by_index(index, values, n)
    assert got.shape == want.shape and np.array_equal(got, want)
