"""The slab benchmark's readers of PoissonRecon server output, on hand-made files (the server
itself is built only on demand, by scripts/build_poissonrecon.sh)."""

import os
import sys

import numpy as np
import pytest

from conftest import REPO

sys.path.insert(0, os.path.join(REPO, "examples"))
import slab_benchmark as sb  # noqa: E402


def polygon_ply(path, vertices, density, polygons):
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(vertices)}\n"
              "property float x\nproperty float y\nproperty float z\nproperty float value\n"
              f"element face {len(polygons)}\nproperty list int int vertex_indices\n"
              "end_header\n")
    rows = np.column_stack([vertices, density]).astype("<f4")
    ints = np.concatenate([[len(p), *p] for p in polygons]).astype("<i4")
    with open(path, "wb") as fh:
        fh.write(header.encode())
        fh.write(rows.tobytes())
        fh.write(ints.tobytes())


def test_polygons_are_fanned_and_keep_their_edges(tmp_path):
    # a quad and a pentagon sharing the edge 1-2, and a triangle
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2.5, 0.5, 0],
                  [2, 1, 0], [5, 5, 0], [6, 5, 0], [5, 6, 0]], dtype=float)
    polygons = [[0, 1, 2, 3], [1, 4, 5, 6, 2], [7, 8, 9]]
    path = str(tmp_path / "mesh.ply")
    polygon_ply(path, v, np.arange(10.0), polygons)
    vertices, density, triangles = sb.read_polygon_ply(path)
    np.testing.assert_allclose(vertices, v)
    np.testing.assert_allclose(density, np.arange(10.0))
    assert len(triangles) == 2 + 3 + 1
    from mpirecon.quality import edge_use_counts
    edges, counts = edge_use_counts(triangles)
    open_edges = {tuple(e) for e in edges[counts == 1]}
    polygon_edges = {tuple(sorted((p[i], p[(i + 1) % len(p)])))
                     for p in polygons for i in range(len(p))}
    assert open_edges == polygon_edges - {(1, 2)}     # 1-2 is shared by quad and pentagon


def test_a_file_without_densities_is_refused(tmp_path):
    path = tmp_path / "plain.ply"
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 0\n"
                     b"property float x\nproperty float y\nproperty float z\n"
                     b"element face 0\nproperty list int int vertex_indices\nend_header\n")
    with pytest.raises(ValueError, match="expected x y z value"):
        sb.read_polygon_ply(str(path))


def test_slab_boundaries_from_the_server_log():
    # the server prints the unpadded ranges first, then the padded ones
    log = ("Connected to process: 1 / 3\nConnected to process: 2 / 3\n"
           "Connected to process: 3 / 3\n"
           "Range[ 0 ]: [ 0 , 12 )\nRange[ 1 ]: [ 12 , 20 )\nRange[ 2 ]: [ 20 , 32 )\n"
           "Range[ 0 ]: [ 0 , 16 )\nRange[ 1 ]: [ 8 , 24 )\nRange[ 2 ]: [ 16 , 32 )\n")
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([150.0, 100.0, 20.0])
    side = 1.1 * 150.0
    got = sb.slab_boundaries(log, lo, hi)
    x0 = 75 - side / 2
    np.testing.assert_allclose(got, [x0 + 12 * side / 32, x0 + 20 * side / 32])


def test_points_round_trip_through_the_ply_writer(tmp_path):
    xyz = np.random.default_rng(1).uniform(0, 100, (50, 3))
    normals = np.tile([0.0, 0.0, 1.0], (50, 1))
    path = str(tmp_path / "points.ply")
    sb.write_points_ply(path, xyz, normals)
    data = open(path, "rb").read()
    body = data[data.index(b"end_header\n") + 11:]
    rows = np.frombuffer(body, dtype="<f4").reshape(50, 6)
    np.testing.assert_allclose(rows[:, :3], xyz, rtol=1e-6)
    np.testing.assert_allclose(rows[:, 3:], normals)
