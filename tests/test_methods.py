"""Each surface method on synthetic clouds with known surfaces: distances from the mesh to the
true surface (mesh vertices to surface) and from the surface to the mesh (fresh samples of the
true surface to the nearest triangle), against bounds stated per method."""

import numpy as np
import pytest

from mpirecon.config import (
    AlphaConfig,
    BallPivotingConfig,
    NormalsConfig,
    PoissonConfig,
    ReconstructionConfig,
)
from mpirecon.geometry.distance import point_to_mesh_distances
from mpirecon.geometry.grid import make_grid
from mpirecon.store.inputs import PointCloud
from mpirecon.surface.chunk import mesh_chunk


def sphere_points(n, seed, radius=1.0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * radius + [100.0, 200.0, 10.0], v


def plane_points(n, seed, noise):
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(0, 10, n), rng.uniform(0, 10, n),
                           rng.normal(0, noise, n)])
    return xyz, np.tile([0.0, 0.0, 1.0], (n, 1))


def building_points(seed, density=100):
    """Flat terrain 20 m x 20 m with a 6 x 6 x 4 m box on it: ground, roof and four walls,
    each sampled evenly with its outward normal."""
    rng = np.random.default_rng(seed)
    parts = []

    def sample(area, make):
        parts.append(make(rng.uniform(size=(int(area * density), 2))))

    ground = lambda u: (np.column_stack([u * 20, np.zeros(len(u))]), (0, 0, 1))  # noqa: E731
    sample(400, ground)
    sample(36, lambda u: (np.column_stack([7 + u * 6, np.full(len(u), 4.0)]), (0, 0, 1)))
    for axis, value, sign in ((0, 7.0, -1), (0, 13.0, 1), (1, 7.0, -1), (1, 13.0, 1)):
        def wall(u, axis=axis, value=value, sign=sign):
            xyz = np.empty((len(u), 3))
            xyz[:, axis] = value
            xyz[:, 1 - axis] = 7 + u[:, 0] * 6
            xyz[:, 2] = u[:, 1] * 4
            n = [0.0, 0.0, 0.0]
            n[axis] = sign
            return xyz, tuple(n)
        sample(24, wall)
    xyz = np.concatenate([p[0] for p in parts])
    normals = np.concatenate([np.tile(p[1], (len(p[0]), 1)) for p in parts])
    ground_pts = ~((xyz[:, 0] > 7) & (xyz[:, 0] < 13) & (xyz[:, 1] > 7) & (xyz[:, 1] < 13)
                   & (xyz[:, 2] == 0))  # no ground under the building
    return xyz[ground_pts], normals[ground_pts]


def building_distance(p):
    """Distance from points to the terrain-plus-box surface."""
    inside = (p[:, 0] >= 7) & (p[:, 0] <= 13) & (p[:, 1] >= 7) & (p[:, 1] <= 13)
    d_ground = np.where(inside, np.inf, np.abs(p[:, 2]))
    # to the box's roof and walls: distance to the box surface (solid 7..13 x 7..13 x 0..4)
    lo, hi = np.array([7, 7, -1e9]), np.array([13, 13, 4.0])
    outside = np.maximum(np.maximum(lo - p, p - hi), 0)
    out_d = np.linalg.norm(outside, axis=1)
    in_d = np.min(np.concatenate([p - lo, hi - p], axis=1), axis=1)
    d_box = np.where(out_d > 0, out_d, in_d)
    # the ground outside the box's footprint also counts
    d_ground_out = np.where(inside, np.inf, np.abs(p[:, 2]))
    return np.minimum(np.minimum(d_ground, d_box), d_ground_out)


def run(xyz, normals, method, **kw):
    config = ReconstructionConfig(
        method=method, normals=NormalsConfig(k=16),
        poisson=PoissonConfig(resolution=kw.get("resolution"), depth=kw.get("depth"),
                              density_quantile=kw.get("trim", 0.02)),
        bpa=BallPivotingConfig(radii=kw.get("radii")), alpha=AlphaConfig(alpha=kw.get("alpha")))
    x0, y0 = xyz[:, :2].min(axis=0)
    x1, y1 = xyz[:, :2].max(axis=0)
    chunk = make_grid((x0, y0, x1, y1), 1, 1, 0.05)[0]
    result = mesh_chunk(chunk, PointCloud(xyz, normal=normals), config)
    assert result.status == "done", result.message
    return result.mesh


SPHERE_BOUNDS = {  # method: (mean |vertex - surface|, p95, mean surface -> mesh, p95)
    "poisson": (0.005, 0.015, 0.005, 0.015),
    "bpa": (1e-9, 1e-9, 0.01, 0.02),
    "alpha": (0.004, 0.008, 0.01, 0.03),
}


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_sphere(method):
    xyz, normals = sphere_points(20_000, 1)
    if method == "alpha":
        # points exactly on a sphere have one Delaunay circumsphere, the sphere itself: their
        # alpha shape is empty for any alpha below the radius. A scan has noise; so does this.
        xyz = xyz + normals * np.random.default_rng(7).normal(0, 0.003, (len(xyz), 1))
    mesh = run(xyz, normals, method, depth=7)
    to_surface = np.abs(np.linalg.norm(mesh.vertices - [100, 200, 10], axis=1) - 1.0)
    probe, _ = sphere_points(5_000, 2)
    to_mesh = point_to_mesh_distances(mesh, probe)
    figures = (to_surface.mean(), np.quantile(to_surface, 0.95), to_mesh.mean(),
               np.quantile(to_mesh, 0.95))
    print(method, "sphere", [round(float(f), 5) for f in figures])
    for value, bound in zip(figures, SPHERE_BOUNDS[method]):
        assert value <= bound + 1e-7, (method, figures)


# samples of the true surface within this of the mesh (95th percentile on the plane, 90th on
# roof and wall): alpha shapes at the automatic alpha (3 spacings) leave small holes in noisy
# flat areas, the other two cover them
COVERAGE = {"poisson": 0.05, "bpa": 0.05, "alpha": 0.1}
PLANE_BOUNDS = {"poisson": (0.01, 0.03), "bpa": (0.01, 0.03), "alpha": (0.01, 0.03)}


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_noisy_plane(method):
    xyz, normals = plane_points(20_000, 3, noise=0.005)
    mesh = run(xyz, normals, method, resolution=0.1)
    inner = (mesh.vertices[:, :2].min(axis=1) > 1) & (mesh.vertices[:, :2].max(axis=1) < 9)
    z = np.abs(mesh.vertices[inner, 2])
    print(method, "plane", round(float(z.mean()), 5), round(float(np.quantile(z, 0.95)), 5))
    assert z.mean() <= PLANE_BOUNDS[method][0] and np.quantile(z, 0.95) <= PLANE_BOUNDS[method][1]
    # the surface covers the plane: samples of the true plane are near the mesh
    rng = np.random.default_rng(4)
    probe = np.column_stack([rng.uniform(1, 9, 2000), rng.uniform(1, 9, 2000), np.zeros(2000)])
    assert np.quantile(point_to_mesh_distances(mesh, probe), 0.95) < COVERAGE[method]


BUILDING_BOUNDS = {"poisson": (0.02, 0.05), "bpa": (0.003, 0.005), "alpha": (0.003, 0.005)}


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_building_on_terrain(method):
    xyz, normals = building_points(5)
    xyz = xyz + np.random.default_rng(8).normal(0, 0.002, xyz.shape)  # 2 mm, like a scanner
    mesh = run(xyz, normals, method, resolution=0.1)
    d = building_distance(mesh.vertices)
    print(method, "building", round(float(d.mean()), 5), round(float(np.quantile(d, 0.95)), 5))
    assert d.mean() <= BUILDING_BOUNDS[method][0] + 1e-7
    assert np.quantile(d, 0.95) <= BUILDING_BOUNDS[method][1] + 1e-7
    # roof and walls are meshed: samples of each are close to the mesh
    rng = np.random.default_rng(6)
    u = rng.uniform(7.5, 12.5, (500, 2))
    roof = np.column_stack([u, np.full(500, 4.0)])
    wall = np.column_stack([np.full(500, 13.0), u[:, 0], rng.uniform(0.5, 3.5, 500)])
    for probe in (roof, wall):
        assert np.quantile(point_to_mesh_distances(mesh, probe), 0.9) < 2 * COVERAGE[method]


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_input_colour_becomes_vertex_colour(method):
    """A plane coloured by x (red ramp) and y (green ramp): pivoting and alpha keep each input
    point's colour exactly; Poisson interpolates it, so its colours follow the ramps."""
    xyz, normals = plane_points(8_000, 9, noise=0.002)
    rgb = np.column_stack([xyz[:, 0] * 25.5, xyz[:, 1] * 25.5, np.full(len(xyz), 128)])
    rgb = np.rint(rgb).astype(np.uint16)
    config = ReconstructionConfig(method=method, poisson=PoissonConfig(resolution=0.1))
    chunk = make_grid((0.0, 0.0, 10.0, 10.0), 1, 1, 0.05)[0]
    result = mesh_chunk(chunk, PointCloud(xyz, rgb=rgb, normal=normals), config, rgb_max=255)
    mesh = result.mesh
    assert mesh.colors is not None and mesh.colors.dtype == np.uint8
    expected = np.column_stack([mesh.vertices[:, 0] * 25.5, mesh.vertices[:, 1] * 25.5,
                                np.full(mesh.n_vertices, 128)])
    error = np.abs(mesh.colors.astype(float) - expected)
    inner = (mesh.vertices[:, :2].min(axis=1) > 0.5) & (mesh.vertices[:, :2].max(axis=1) < 9.5)
    if method == "poisson":
        assert np.median(error[inner]) <= 3
    else:  # input points: their own colour, to the rounding of the ramp
        assert np.max(error[inner]) <= 0.5 + 1e-9


def test_exactly_coplanar_points_alpha_refuses_the_others_mesh():
    """Alpha shapes bound volumes: points exactly on one plane bound none (the joggled
    tetrahedra are slivers), so the chunk fails with that reason; pivoting and Poisson mesh
    the plane. A ground plane that is exactly flat next to other geometry is fine for alpha
    (test_building_on_terrain: 2 mm noise; and the joggle keeps Qhull fast there)."""
    import time

    from mpirecon.errors import ChunkError

    rng = np.random.default_rng(10)
    xyz = np.column_stack([rng.uniform(0, 10, 20_000), rng.uniform(0, 10, 20_000),
                           np.zeros(20_000)])
    normals = np.tile([0.0, 0.0, 1.0], (len(xyz), 1))
    t0 = time.monotonic()
    with pytest.raises(ChunkError, match="coplanar"):
        run(xyz, normals, "alpha")
    assert time.monotonic() - t0 < 10
    for method in ("poisson", "bpa"):
        mesh = run(xyz, normals, method, resolution=0.1)
        # Poisson curls up a little at the plane's outer edge (5 cm at most), flat inside
        inner = (mesh.vertices[:, :2].min(axis=1) > 0.5) & (mesh.vertices[:, :2].max(axis=1) < 9.5)
        z = np.abs(mesh.vertices[:, 2])
        assert mesh.n_triangles > 10_000 and z.max() < 0.1 and z[inner].max() < 0.005


def test_small_holes_are_filled_on_request():
    """A plane with a 0.3 m round hole in its points: pivoting leaves the hole open; with
    --fill-holes 3 (border length) it is closed."""
    from mpirecon.geometry.topology import boundary_edges

    xyz, normals = plane_points(20_000, 11, noise=0.0)
    keep = np.hypot(xyz[:, 0] - 5, xyz[:, 1] - 5) > 0.3
    xyz, normals = xyz[keep], normals[keep]
    probe = np.array([[5.0, 5.0, 0.0]])

    def hole_open(mesh):
        return point_to_mesh_distances(mesh, probe)[0] > 0.05

    plain = run(xyz, normals, "bpa", radii=(0.1, 0.2))
    config = ReconstructionConfig(method="bpa",
                                  bpa=BallPivotingConfig(radii=(0.1, 0.2), fill_holes=3.0))
    chunk = make_grid((0.0, 0.0, 10.0, 10.0), 1, 1, 0.05)[0]
    filled = mesh_chunk(chunk, PointCloud(xyz, normal=normals), config).mesh
    assert hole_open(plain) and not hole_open(filled)
    assert len(boundary_edges(filled)) < len(boundary_edges(plain))


def test_a_chunk_with_fewer_points_than_the_neighbourhood_is_empty():
    xyz, normals = plane_points(10, 12, noise=0.0)
    config = ReconstructionConfig(min_points=3)  # the 16 neighbours of --knn decide
    chunk = make_grid((0.0, 0.0, 10.0, 10.0), 1, 1, 0.05)[0]
    result = mesh_chunk(chunk, PointCloud(xyz, normal=normals), config)
    assert result.status == "empty" and "fewer than 16" in result.message
    assert result.mesh.n_triangles == 0
