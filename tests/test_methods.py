"""Each surface method on synthetic clouds with known surfaces: distances from the mesh to the
true surface (samples spread over the mesh's triangles) and from the surface to the mesh (fresh
samples of the true surface to the nearest triangle), against bounds of 1.5 times what each
method measured."""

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


def mesh_samples(mesh, n=20_000, seed=0):
    """Points spread evenly over the mesh's triangles (by area): what the mesh claims is
    surface, triangles included (for pivoting and alpha the vertices are input points, so
    their distance to the surface says nothing of the triangles between them)."""
    rng = np.random.default_rng(seed)
    tri = mesh.vertices[mesh.triangles]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    t = tri[rng.choice(len(tri), n, p=area / area.sum())]
    u, v = rng.uniform(size=(2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


# Each bound is MARGIN times what was measured on 2026-12-15 (metres; docs/methods.md): the
# test fails where a method gets half again worse, not only where it breaks.
MARGIN = 1.5
SPHERE = {  # method: (mesh -> surface mean, p95, surface -> mesh mean, p95)
    "poisson": (0.00015, 0.00045, 0.00077, 0.00060),
    "bpa": (0.00020, 0.00046, 0.00019, 0.00045),
    "alpha": (0.00192, 0.00466, 0.00297, 0.01317),
}


def within(figures, measured, what):
    for value, bound in zip(figures, measured):
        assert value <= MARGIN * bound, (what, [round(float(f), 5) for f in figures], measured)


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_sphere(method):
    xyz, normals = sphere_points(20_000, 1)
    if method == "alpha":
        # points exactly on a sphere have one Delaunay circumsphere, the sphere itself: their
        # alpha shape is empty for any alpha below the radius. A scan has noise; so does this.
        xyz = xyz + normals * np.random.default_rng(7).normal(0, 0.003, (len(xyz), 1))
    mesh = run(xyz, normals, method, depth=7)
    to_surface = np.abs(np.linalg.norm(mesh_samples(mesh) - [100, 200, 10], axis=1) - 1.0)
    probe, _ = sphere_points(5_000, 2)
    to_mesh = point_to_mesh_distances(mesh, probe)
    within((to_surface.mean(), np.quantile(to_surface, 0.95), to_mesh.mean(),
            np.quantile(to_mesh, 0.95)), SPHERE[method], (method, "sphere"))


PLANE = {  # method: (mesh -> plane mean, p95 inside 1..9 m, plane samples -> mesh p95)
    "poisson": (0.00209, 0.00462, 0.00472),
    "bpa": (0.00275, 0.00683, 0.01068),
    "alpha": (0.00305, 0.00753, 0.07390),  # alpha at 3 spacings leaves small holes
}


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_noisy_plane(method):
    xyz, normals = plane_points(20_000, 3, noise=0.005)
    mesh = run(xyz, normals, method, resolution=0.1)
    samples = mesh_samples(mesh)
    inner = (samples[:, :2].min(axis=1) > 1) & (samples[:, :2].max(axis=1) < 9)
    z = np.abs(samples[inner, 2])
    rng = np.random.default_rng(4)
    probe = np.column_stack([rng.uniform(1, 9, 2000), rng.uniform(1, 9, 2000), np.zeros(2000)])
    within((z.mean(), np.quantile(z, 0.95),
            np.quantile(point_to_mesh_distances(mesh, probe), 0.95)), PLANE[method],
           (method, "plane"))


BUILDING = {  # method: (mesh -> surface mean, p95, roof samples -> mesh p90, wall p90)
    "poisson": (0.00184, 0.00471, 0.00195, 0.00281),
    "bpa": (0.00143, 0.00299, 0.00255, 0.00254),
    "alpha": (0.00384, 0.02293, 0.13310, 0.16934),  # alpha leaves holes in roof and walls
}


@pytest.mark.parametrize("method", ["poisson", "bpa", "alpha"])
def test_building_on_terrain(method):
    xyz, normals = building_points(5)
    xyz = xyz + np.random.default_rng(8).normal(0, 0.002, xyz.shape)  # 2 mm, like a scanner
    mesh = run(xyz, normals, method, resolution=0.1)
    d = building_distance(mesh_samples(mesh))
    rng = np.random.default_rng(6)
    u = rng.uniform(7.5, 12.5, (500, 2))
    roof = np.column_stack([u, np.full(500, 4.0)])
    wall = np.column_stack([np.full(500, 13.0), u[:, 0], rng.uniform(0.5, 3.5, 500)])
    covered = [np.quantile(point_to_mesh_distances(mesh, p), 0.9) for p in (roof, wall)]
    within((d.mean(), np.quantile(d, 0.95), *covered), BUILDING[method], (method, "building"))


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
