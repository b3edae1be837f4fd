import numpy as np
import pytest

from mpirecon.geometry.grid import make_grid
from mpirecon.geometry.mesh import Mesh, concatenate, crop_to_box, drop_vertices
from mpirecon.geometry.topology import boundary_edges, non_manifold_edge_count
from mpirecon.output.ply import write_ply
from mpirecon.output.read import read_mesh


def grid_mesh(n=10, size=10.0, origin=(0.0, 0.0)):
    """A flat n x n square grid of 2 n^2 triangles."""
    xs = np.linspace(0, size, n + 1) + origin[0]
    ys = np.linspace(0, size, n + 1) + origin[1]
    gx, gy = np.meshgrid(xs, ys)
    vertices = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    tris = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            tris += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return Mesh(vertices, np.array(tris, dtype=np.int64))


def test_crop_gives_each_triangle_to_exactly_one_core_box():
    mesh = grid_mesh()
    parts = [crop_to_box(mesh, c.core) for c in make_grid((0, 0, 10, 10), 3, 3, 0.05)]
    assert sum(p.n_triangles for p in parts) == mesh.n_triangles
    for p in parts:  # indices stay in range and no unused vertex is kept
        assert p.triangles.min() >= 0 and p.triangles.max() < p.n_vertices
        assert len(np.unique(p.triangles)) == p.n_vertices


def test_drop_vertices_removes_the_triangles_that_use_them():
    mesh = grid_mesh(2, 2.0)
    keep = np.ones(mesh.n_vertices, bool)
    keep[4] = False  # the centre vertex is used by six of the eight triangles
    out = drop_vertices(mesh, keep)
    assert out.n_triangles == 2 and out.n_vertices == 6


def test_concatenate_shifts_indices():
    a, b = grid_mesh(1, 1.0), grid_mesh(1, 1.0, origin=(5.0, 0.0))
    m = concatenate([a, b])
    assert m.n_vertices == 8 and m.n_triangles == 4
    np.testing.assert_array_equal(m.vertices[m.triangles[2:]], b.vertices[b.triangles])


def test_ply_round_trip_keeps_georeferenced_precision(tmp_path):
    mesh = grid_mesh(4, 50.0, origin=(770500.123456, 6277500.654321))
    mesh.vertices[:, 2] = 43.217
    mesh.colors = np.arange(mesh.n_vertices * 3, dtype=np.uint8).reshape(-1, 3)
    path = str(tmp_path / "m.ply")
    write_ply(path, mesh)
    back = read_mesh(path)
    np.testing.assert_array_equal(back.vertices, mesh.vertices)  # float64, bit-exact
    np.testing.assert_array_equal(back.triangles, mesh.triangles)
    np.testing.assert_array_equal(back.colors, mesh.colors)
    assert not list(tmp_path.glob("*.tmp-*"))


def test_open3d_reads_our_ply(tmp_path):
    import open3d as o3d

    mesh = grid_mesh(3, 30.0, origin=(770500.0, 6277500.0))
    write_ply(str(tmp_path / "m.ply"), mesh)
    o3 = o3d.io.read_triangle_mesh(str(tmp_path / "m.ply"))
    assert len(o3.triangles) == mesh.n_triangles
    np.testing.assert_allclose(np.asarray(o3.vertices), mesh.vertices, rtol=0, atol=1e-6)


def test_edge_figures_of_a_grid():
    mesh = grid_mesh(4, 4.0)
    assert len(boundary_edges(mesh)) == 16  # the square's perimeter
    assert non_manifold_edge_count(mesh) == 0
    three = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]]),
                 np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]))
    assert non_manifold_edge_count(three) == 1


def test_edge_manifold_removes_the_smallest_triangles_at_a_crowded_edge():
    from mpirecon.geometry.topology import edge_manifold, edge_use_counts

    # four triangles on the edge (0, 1): fins of heights 1, 2, 3, 4; and a separate good pair
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, 0, 2], [0.5, -3, 0], [0.5, 0, -4],
                  [5, 0, 0], [6, 0, 0], [5, 1, 0], [6, 1, 0]], dtype=float)
    t = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5], [6, 7, 8], [7, 9, 8]])
    mesh = Mesh(v, t, np.zeros((10, 3), np.uint8), np.zeros((10, 3), np.float32))
    fixed, removed = edge_manifold(mesh)
    assert removed == 2 and fixed.n_triangles == 4
    _, counts = edge_use_counts(fixed.triangles)
    assert counts.max() == 2
    kept_heights = sorted(np.ptp(fixed.vertices[tri], axis=0)[1:].max() for tri in fixed.triangles
                          if 0.0 in fixed.vertices[tri][:, 0])
    assert kept_heights == [3.0, 4.0]  # the two largest fins stay
    assert fixed.n_vertices == 8 and len(fixed.colors) == 8  # the lost fins' apexes go too
    same, none = edge_manifold(fixed)
    assert none == 0 and same.n_triangles == 4


def test_ply_face_indices_widen_past_two_to_the_31_vertices(tmp_path):
    """int while every index fits, uint up to 2^32 vertices, int64 beyond: no int32 limit in
    the writer. A small mesh written with the wider types reads back alike."""
    from mpirecon.output import ply

    assert ply.index_type(2 ** 31) == ("int", "<i4")
    assert ply.index_type(2 ** 31 + 1) == ("uint", "<u4")
    assert ply.index_type(2 ** 32 + 1) == ("int64", "<i8")
    assert b"property list uchar uint vertex_indices" in ply.ply_header(2 ** 31 + 5, 1, False)
    tri = np.array([[2 ** 31 + 1, 0, 3]], dtype=np.int64)
    rec = ply.face_records(tri, 2 ** 31 + 5)
    assert rec.dtype["v"].base == np.dtype("<u4") and int(rec["v"][0, 0]) == 2 ** 31 + 1
    with pytest.raises(ValueError, match="past the mesh"):
        ply.face_records(tri, 2 ** 31)
    mesh = grid_mesh(n=4)
    for n, name in ((2 ** 31 + 1, "uint"), (2 ** 32 + 1, "int64")):
        path = str(tmp_path / f"{name}.ply")
        header = ply.ply_header(mesh.n_vertices, mesh.n_triangles, False)
        header = header.replace(b"uchar int vertex", f"uchar {name} vertex".encode())
        faces = np.empty(mesh.n_triangles, dtype=ply.face_dtype(n))
        faces["n"], faces["v"] = 3, mesh.triangles
        with open(path, "wb") as fh:
            fh.write(header)
            fh.write(ply.vertex_records(mesh, False).tobytes())
            fh.write(faces.tobytes())
        back = read_mesh(path)
        np.testing.assert_array_equal(back.triangles, mesh.triangles)


def test_edge_counts_by_integer_keys_match_counting_rows():
    from mpirecon.geometry.topology import (
        _unique_edges,
        directed_boundary_edges,
        edge_use_counts,
        triangle_edges,
    )

    rng = np.random.default_rng(3)
    triangles = rng.integers(0, 40, size=(500, 3))
    edges = triangle_edges(triangles)
    rows, counts = np.unique(edges, axis=0, return_counts=True)
    got, got_counts = edge_use_counts(triangles)
    assert np.array_equal(got, rows) and np.array_equal(got_counts, counts)
    _, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    _, got_inverse, got_counts = _unique_edges(edges, return_inverse=True, return_counts=True)
    assert np.array_equal(got_inverse.reshape(-1), inverse.reshape(-1))
    assert np.array_equal(got_counts, counts)
    # a single triangle: all three edges open, as it traverses them
    assert sorted(map(tuple, directed_boundary_edges(np.array([[0, 1, 2]])))) == \
        [(0, 1), (1, 2), (2, 0)]
    # vertex ids past 3 billion: keys would overflow, the rows are counted instead
    big = np.array([[0, 3_000_000_001, 5], [5, 3_000_000_001, 0]], dtype=np.int64)
    got, counts = edge_use_counts(big)
    assert got.tolist() == [[0, 5], [0, 3_000_000_001], [5, 3_000_000_001]]
    assert counts.tolist() == [2, 2, 2]
