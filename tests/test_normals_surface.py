import numpy as np
import pytest
from conftest import plane_cloud

from mpirecon.errors import ChunkError
from mpirecon.geometry.distance import point_to_mesh_distances
from mpirecon.geometry.mesh import Mesh
from mpirecon.surface.lattice import cell_for_depth, lattice_cube
from mpirecon.surface.methods import poisson
from mpirecon.surface.normals import estimate_normals, orient_towards_direction
from mpirecon.surface.trim import SUPPORT_MIN_CELLS, auto_support_radius, support_mask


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


def test_lattice_cube_is_aligned_and_holds_the_points():
    rng = np.random.default_rng(5)
    xyz = rng.uniform(0, 1, (1000, 3)) * [55.0, 52.0, 23.0] + [770497.5, 6277497.5, 20.2]
    origin = (770500.0, 6277500.0, 20.21)
    lat = lattice_cube(xyz, 0.2, origin, margin=2.75)
    steps = (np.asarray(lat.corner) - origin) / 0.2
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)  # a lattice point
    assert np.all(np.asarray(lat.corner) <= xyz.min(axis=0) - 2.75)
    assert np.all(np.asarray(lat.corner) + lat.side >= xyz.max(axis=0) + 2.75)
    assert lat.depth == 9  # 55 + 5.5 m needs 303 cells: 512


def test_cell_for_depth_fits_the_chunk_in_that_depth():
    for extent, depth in ((82.5, 9), (165.0, 10), (10.0, 6)):
        cell = cell_for_depth(extent, depth)
        xyz = np.array([[0.0, 0.0, 0.0], [extent, extent, 1.0]])
        margin = max(0.05 * extent, 8 * cell)
        assert lattice_cube(xyz, cell, (0.3, 0.7, 0.1), margin).depth == depth


def test_poisson_on_a_lattice_puts_vertices_on_lattice_edges():
    xyz = plane_cloud(8000, 10.0, z=lambda x, y: 0.2 * np.sin(x), noise=0.005) + [100.0, 200.0, 5.0]
    normals = orient_towards_direction(estimate_normals(xyz, 16))
    lat = lattice_cube(xyz, 0.25, (0.0, 0.0, 0.0), margin=2.0)
    surface = poisson(xyz, normals, None, depth=1, lattice=lat)
    on = [np.abs(((surface.vertices[:, a] - lat.corner[a]) / 0.25 + 0.5) % 1 - 0.5) < 1e-3
          for a in range(3)]
    assert np.mean(np.sum(on, axis=0) >= 2) > 0.95  # marching-cubes vertices: 2 of 3 on it


def test_support_mask_keeps_only_vertices_near_data():
    data = np.array([[0.0, 0.0], [1.0, 0.0]])
    verts = np.array([[0.0, 0.3, 5.0], [0.5, 0.0, -3.0], [3.0, 0.0, 0.0]])
    assert support_mask(verts, data, 0.5).tolist() == [True, True, False]


def test_automatic_support_radius_is_four_spacings_but_never_below_the_cell():
    assert auto_support_radius(4.0, 0.1, 0.05) == pytest.approx(0.4)
    # a spacing estimate far below the cell (what duplicates once made of it) cannot take
    # the radius under what the lattice resolves
    assert auto_support_radius(4.0, 0.01, 0.6) == pytest.approx(SUPPORT_MIN_CELLS * 0.6)
    assert auto_support_radius(4.0, 0.0, 0.6) == pytest.approx(SUPPORT_MIN_CELLS * 0.6)


def test_poisson_recovers_a_noisy_plane_at_georeferenced_coordinates():
    xyz = plane_cloud(20000, 20.0, z=lambda x, y: 0.1 * x, noise=0.02)
    xyz += [770500.0, 6277500.0, 30.0]
    normals = orient_towards_direction(estimate_normals(xyz, 16))
    surface = poisson(xyz, normals, None, depth=7)
    mesh = Mesh(surface.vertices, surface.triangles)
    d = point_to_mesh_distances(mesh, xyz)
    assert np.mean(d) < 0.03 and np.quantile(d, 0.95) < 0.06
