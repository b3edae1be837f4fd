"""Point-to-mesh distances in numpy and scipy (mpirecon/geometry/distance.py): the kernel on
cases with a known answer, the search against brute force (the bound that makes it exact), and
against Open3D's ray-casting scene, which it replaces."""

import numpy as np
import pytest

from mpirecon.geometry.distance import point_to_mesh_distances, point_triangle_sq
from mpirecon.geometry.mesh import Mesh

TRIANGLE = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])


@pytest.mark.parametrize("point, distance", [
    ((0.5, 0.5, 3.0), 3.0),                      # above the inside: to the plane
    ((0.5, 0.5, 0.0), 0.0),                      # in it
    ((-3.0, -4.0, 0.0), 5.0),                    # beyond a corner
    ((1.0, -2.0, 0.0), 2.0),                     # beyond an edge, in the plane
    ((2.0, 2.0, 1.0), np.sqrt(2.0 + 1.0)),       # beyond the long edge, above it
])
def test_the_kernel_measures_to_the_plane_an_edge_or_a_corner(point, distance):
    got = point_triangle_sq(np.array([point]), TRIANGLE[None])[0]
    assert np.isclose(np.sqrt(got), distance, rtol=0, atol=1e-12)


def test_a_degenerate_triangle_is_measured_to_its_segment():
    flat = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]])  # three in a row
    assert np.isclose(point_triangle_sq(np.array([[1.0, 1.0, 0.0]]), flat)[0], 1.0)
    point = np.zeros((1, 3, 3))  # three corners in one place
    assert point_triangle_sq(np.array([[0.0, 3.0, 4.0]]), point)[0] == 25.0


def test_the_kernel_is_the_nearest_of_a_dense_sample_of_the_triangle():
    """Against a reference that shares none of its code: 200 random triangles and points, the
    triangle sampled on a barycentric grid; the exact distance is at most the sample's
    nearest, and no further below it than the grid's spacing."""
    rng = np.random.default_rng(5)
    steps = 60
    u, v = np.meshgrid(np.linspace(0, 1, steps + 1), np.linspace(0, 1, steps + 1))
    keep = (u + v) <= 1
    u, v = u[keep], v[keep]
    for _ in range(200):
        tri = rng.normal(size=(3, 3))
        p = rng.normal(size=3) * 2
        samples = tri[0] + u[:, None] * (tri[1] - tri[0]) + v[:, None] * (tri[2] - tri[0])
        nearest = np.linalg.norm(samples - p, axis=1).min()
        exact = np.sqrt(point_triangle_sq(p[None], tri[None])[0])
        longest = max(np.linalg.norm(tri[i] - tri[j]) for i, j in ((0, 1), (1, 2), (0, 2)))
        assert exact <= nearest + 1e-12
        assert nearest - exact <= 2 * longest / steps


def _random_mesh(rng, trial):
    nv = int(rng.integers(3, 300))
    vertices = rng.normal(size=(nv, 3)) * [0.01, 1.0, 100.0][trial % 3]
    if trial % 4 == 0:
        vertices[:10] *= 50  # a few large triangles among small ones
    triangles = rng.integers(0, nv, (int(rng.integers(1, 400)), 3))
    return Mesh(vertices, triangles)


def test_the_search_finds_the_nearest_triangle_of_all():
    """Brute force over every triangle for every point, on meshes of mixed triangle sizes
    (several radius groups), degenerate triangles, and points near and far."""
    rng = np.random.default_rng(3)
    for trial in range(24):
        mesh = _random_mesh(rng, trial)
        points = rng.normal(size=(400, 3)) * [0.1, 1.0, 50.0][trial % 3]
        got = point_to_mesh_distances(mesh, points)
        corners = mesh.vertices[mesh.triangles]
        brute = np.sqrt([point_triangle_sq(np.repeat(p[None], len(corners), 0), corners).min()
                         for p in points])
        assert np.allclose(got, brute, rtol=1e-12, atol=1e-12 * np.abs(brute).max())


def test_no_triangles_and_no_points():
    empty = Mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64))
    assert np.isinf(point_to_mesh_distances(empty, np.zeros((2, 3)))).all()
    assert point_to_mesh_distances(Mesh(TRIANGLE, np.array([[0, 1, 2]])),
                                   np.zeros((0, 3))).shape == (0,)


def terrain(n=300, cell=0.5, seed=1):
    """A rolling terrain of 2 n^2 triangles at georeferenced coordinates."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n + 1) * cell, np.arange(n + 1) * cell)
    z = 3 * np.sin(x / 20) * np.cos(y / 15) + rng.normal(0, 0.05, x.shape)
    vertices = np.c_[x.ravel() + 770_000.0, y.ravel() + 6_277_000.0, z.ravel() + 40.0]
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    triangles = np.r_[np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]]
    return Mesh(vertices, triangles)


def test_the_distances_are_open3ds_on_a_terrain():
    import open3d as o3d

    mesh = terrain()
    rng = np.random.default_rng(2)
    points = mesh.vertices[rng.integers(0, mesh.n_vertices, 20_000)] \
        + rng.normal(0, 0.3, (20_000, 3))
    ours = point_to_mesh_distances(mesh, points)
    origin = mesh.vertices.min(axis=0)  # Open3D computes in float32: near the origin
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((mesh.vertices - origin).astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    theirs = scene.compute_distance(o3d.core.Tensor((points - origin).astype(np.float32)))
    # float32 over a 150 m block: a few micrometres
    assert np.abs(ours - theirs.numpy()).max() < 2e-5

