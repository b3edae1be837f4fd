"""Normals in numpy and scipy (mpirecon/surface/normals.py): each neighbourhood's plane against
a brute-force fit and against Open3D's, which they replace, on real scans; the orientation of
consistent tangent planes against the true outward side of closed and thin objects."""

import os

import numpy as np
import pytest
from conftest import REPO

from mpirecon.output.read import read_mesh
from mpirecon.store.inputs import read_points
from mpirecon.surface.normals import (
    estimate_normals,
    estimate_normals_radius,
    orient_consistent_tangent_planes,
)

AUTZEN = os.path.join(REPO, "tests", "data", "autzen_trim.laz")
BUNNY = os.path.join(REPO, "tests", "data", "bunny.ply")


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between the lines of two sets of normals (sign ignored)."""
    cos = np.abs((a * b).sum(axis=1)) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def _plane_of(points: np.ndarray) -> np.ndarray:
    """The smallest-variance axis of a neighbourhood, directly."""
    centred = points - points.mean(axis=0)
    return np.linalg.eigh(centred.T @ centred)[1][:, 0]


def _brute_neighbours(xyz, i, radius, max_nn=None):
    d = np.linalg.norm(xyz - xyz[i], axis=1)
    near = np.flatnonzero(d <= radius)
    if max_nn:
        near = near[np.argsort(d[near], kind="stable")[:max_nn]]
    return near


@pytest.fixture(scope="module")
def autzen():
    """Autzen's airborne scan (110,000 points, US survey feet), and a radius of 2.5 of its
    spacings from the data: about 11 neighbours on open ground."""
    xyz = read_points(AUTZEN).xyz
    from scipy.spatial import cKDTree

    spacing = float(np.median(cKDTree(xyz).query(xyz[::50], k=2)[0][:, 1]))
    return xyz, 2.5 * spacing


@pytest.mark.parametrize("max_nn", [None, 12])
def test_radius_normals_are_the_plane_of_every_neighbour_in_the_radius(autzen, max_nn):
    xyz, radius = autzen
    rows = np.linspace(0, len(xyz) - 1, 300).astype(np.int64)
    normals = estimate_normals_radius(xyz, radius, max_nn=max_nn)
    k_fallback = estimate_normals(xyz, max(3, max_nn or 8))
    checked = 0
    for i in rows:
        near = _brute_neighbours(xyz, i, radius, max_nn)
        want = _plane_of(xyz[near]) if len(near) >= 3 else k_fallback[i]
        checked += len(near) >= 3
        assert _angles(normals[i:i + 1], want[None])[0] < 1e-4, (i, len(near))
    assert checked > 250  # the radius holds neighbours for most points: the fit is tested


def test_knn_normals_are_open3ds(autzen):
    import open3d as o3d

    xyz, _ = autzen
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz - xyz.mean(axis=0)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
    angles = _angles(estimate_normals(xyz, 16), np.asarray(cloud.normals))
    # the same neighbours and the same plane: only ties among equidistant neighbours and
    # near-equal eigenvalues can differ (none on this scan)
    assert np.quantile(angles, 0.999) < 0.01 and np.mean(angles > 1.0) < 1e-4


@pytest.mark.parametrize("max_nn", [None, 30])
def test_radius_and_hybrid_normals_are_open3ds(autzen, max_nn):
    import open3d as o3d

    xyz, radius = autzen
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz - xyz.mean(axis=0)))
    search = (o3d.geometry.KDTreeSearchParamRadius(radius) if max_nn is None
              else o3d.geometry.KDTreeSearchParamHybrid(radius, max_nn))
    cloud.estimate_normals(search)
    ours = estimate_normals_radius(xyz, radius, max_nn=max_nn)
    angles = _angles(ours, np.asarray(cloud.normals))
    # Open3D gives points with fewer than 3 neighbours another fallback than ours (the
    # nearest points' plane): those aside, the planes agree
    from scipy.spatial import cKDTree

    counts = cKDTree(xyz).query_ball_point(xyz, radius, return_length=True)
    dense = counts >= 3
    assert dense.mean() > 0.9
    assert np.quantile(angles[dense], 0.999) < 0.01 and np.mean(angles[dense] > 1.0) < 1e-3


def _outward_share(xyz, normals, truth) -> float:
    return float(np.mean((normals * truth).sum(axis=1) > 0))


def _sphere(n, centre=(0.0, 0.0, 0.0), radius=1.0, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p * radius + centre, p


def test_tangent_planes_turn_a_sphere_outwards():
    xyz, truth = _sphere(20_000)
    normals = orient_consistent_tangent_planes(xyz, estimate_normals(xyz, 16), 16)
    assert _outward_share(xyz, normals, truth) == 1.0


def test_tangent_planes_turn_each_part_outwards():
    """Two spheres far apart: two parts of the graph, each given its own sign."""
    a, ta = _sphere(5_000, seed=1)
    b, tb = _sphere(5_000, centre=(10.0, 0.0, 0.0), radius=2.0, seed=2)
    xyz, truth = np.vstack([a, b]), np.vstack([ta, tb])
    normals = orient_consistent_tangent_planes(xyz, estimate_normals(xyz, 16), 16)
    assert _outward_share(xyz, normals, truth) == 1.0


def _vertex_normals(mesh) -> np.ndarray:
    corners = mesh.vertices[mesh.triangles]
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    out = np.zeros_like(mesh.vertices)
    for c in range(3):
        np.add.at(out, mesh.triangles[:, c], face)
    return out


@pytest.mark.parametrize("k", [16, 32])
def test_tangent_planes_turn_the_bunny_outwards(k):
    """The bunny's scan against the outward side its own triangles give: 99.90% at k=16 and
    k=32 (Open3D's orientation: 99.7% at k=16; with Hoppe's weight alone, not counting how
    far an edge runs along the normals, 96.5% and 92.9%)."""
    mesh = read_mesh(BUNNY)
    truth = _vertex_normals(mesh)
    known = np.linalg.norm(truth, axis=1) > 0  # 32 vertices are in no triangle
    normals = orient_consistent_tangent_planes(mesh.vertices,
                                               estimate_normals(mesh.vertices, 16), k)
    assert _outward_share(mesh.vertices[known], normals[known], truth[known]) > 0.998


def test_tangent_planes_keep_the_two_sides_of_a_thin_plate_apart():
    """Two faces of a plate two spacings thick: edges across the plate join parallel normals
    of opposite sides, which the propagation must not follow (measured: every normal away from
    the rim outwards; with Hoppe's weight alone one face turns inwards)."""
    rng = np.random.default_rng(0)
    spacing = 0.02
    x, y = (g.ravel() for g in np.meshgrid(np.arange(0, 1, spacing), np.arange(0, 1, spacing)))
    top = np.c_[x, y, np.full_like(x, 2 * spacing)]
    bottom = np.c_[x, y, np.zeros_like(x)]
    xyz = np.vstack([top, bottom]) + rng.normal(0, 0.05 * spacing, (2 * len(x), 3))
    truth = np.vstack([np.tile([0.0, 0.0, 1.0], (len(x), 1)),
                       np.tile([0.0, 0.0, -1.0], (len(x), 1))])
    normals = orient_consistent_tangent_planes(xyz, estimate_normals(xyz, 16), 16)
    # at the rim a neighbourhood holds both faces and its plane stands on edge: inside it
    inner = ((np.abs(xyz[:, :2] - 0.49) < 0.49 - 3 * spacing).all(axis=1))
    assert inner.mean() > 0.7
    assert _outward_share(xyz[inner], normals[inner], truth[inner]) == 1.0
