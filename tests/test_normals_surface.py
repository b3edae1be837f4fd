import numpy as np
import pytest

from mpirecon.errors import ChunkError
from mpirecon.normals import estimate_normals, orient_towards_direction
from mpirecon.quality import point_to_mesh_distances
from mpirecon.mesh import Mesh
from mpirecon.surface import depth_for_resolution, median_spacing_xy, poisson, support_mask

from conftest import plane_cloud


def test_plane_normals_point_up_after_orientation():
    xyz = plane_cloud(3000, noise=0.01)
    normals = orient_towards_direction(estimate_normals(xyz, 16))
    assert np.all(normals[:, 2] > 0.95)


def test_sphere_normals_are_radial():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(5000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    n = estimate_normals(p * 2.0 + 1e6, 16)  # far from the origin: centring keeps precision
    assert np.median(np.abs(np.sum(n * p, axis=1))) > 0.99


def test_too_few_points_for_normals():
    with pytest.raises(ChunkError):
        estimate_normals(np.zeros((2, 3)), 16)


def test_depth_for_resolution():
    assert depth_for_resolution(100.0, 0.2, 1.1) == 10  # 110 / 0.2 = 550 -> 2^10
    assert depth_for_resolution(50.0, 0.2, 1.1) == 9
    assert depth_for_resolution(1.0, 10.0) == 1


def test_support_mask_keeps_only_vertices_near_data():
    data = np.array([[0.0, 0.0], [1.0, 0.0]])
    verts = np.array([[0.0, 0.3, 5.0], [0.5, 0.0, -3.0], [3.0, 0.0, 0.0]])
    assert support_mask(verts, data, 0.5).tolist() == [True, True, False]
    assert median_spacing_xy(np.array([[0.0, 0], [0.2, 0], [0.4, 0]])) == pytest.approx(0.2)


def test_poisson_recovers_a_noisy_plane_at_georeferenced_coordinates():
    xyz = plane_cloud(20000, 20.0, z=lambda x, y: 0.1 * x, noise=0.02)
    xyz += [770500.0, 6277500.0, 30.0]
    normals = orient_towards_direction(estimate_normals(xyz, 16))
    surface = poisson(xyz, normals, None, depth=7)
    mesh = Mesh(surface.vertices, surface.triangles)
    d = point_to_mesh_distances(mesh, xyz)
    assert np.mean(d) < 0.03 and np.quantile(d, 0.95) < 0.06
