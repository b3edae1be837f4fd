"""What mpirecon computes without Open3D since Open3D became optional (issue 39), against
Open3D's own, side by side in one run, both on one thread (OMP_NUM_THREADS=1, set before
Open3D loads; best of --repeats, alternating):

- normals: kNN (k=16), radius and hybrid (radius of 2.5 point spacings, at most 30) on the
  example block and on Autzen; how far apart the two planes are (degrees, median / 99.9% /
  share above 1 degree);
- consistent tangent planes on the Stanford bunny (k=16): the share of normals on the side
  the bunny's own triangles give;
- point-to-mesh distances of 200,000 points to a 2 M-triangle terrain (mpirecon evaluate, the
  3D Tiles levels' geometric error): the largest difference to Open3D's ray-casting scene
  (float32).

Needs Open3D (pip install 'mpirecon[open3d]'). Not part of the test suite; about three minutes
on 2 cores.

    python benchmarks/open3d_replacements_benchmark.py [--repeats 3]
        [--json benchmarks/results/open3d_replacements.json]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ["OMP_NUM_THREADS"] = "1"  # before Open3D's OpenMP starts: one core each

import numpy as np  # noqa: E402
from benchlib import AUTZEN_TILES, EXAMPLE_TILES, REPO, side_by_side, write_json  # noqa: E402

sys.path.insert(0, REPO)

from mpirecon.geometry.distance import point_to_mesh_distances  # noqa: E402
from mpirecon.geometry.mesh import Mesh  # noqa: E402
from mpirecon.output.read import read_mesh  # noqa: E402
from mpirecon.store.inputs import read_points  # noqa: E402
from mpirecon.surface.normals import (  # noqa: E402
    estimate_normals,
    estimate_normals_radius,
    orient_consistent_tangent_planes,
)

BUNNY = os.path.join(REPO, "tests", "data", "bunny.ply")
RESULTS = os.path.join(REPO, "benchmarks", "results", "open3d_replacements.json")


def _timed(ways: dict, repeats: int) -> tuple[dict, dict]:
    got = side_by_side(ways, repeats)
    return got["seconds"], got["results"]


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.abs((a * b).sum(axis=1)) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def open3d_normals(xyz: np.ndarray, search) -> np.ndarray:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.estimate_normals(search)
    return np.asarray(cloud.normals)


def spacing_of(xyz: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    return float(np.median(cKDTree(xyz).query(xyz[::50], k=2)[0][:, 1]))


def normals_rows(repeats: int) -> list[dict]:
    import open3d as o3d

    rows = []
    for block, tiles in (("example block", EXAMPLE_TILES), ("Autzen", AUTZEN_TILES)):
        xyz = np.concatenate([read_points(t).xyz for t in tiles])
        xyz = xyz - xyz.mean(axis=0)  # both ways see the same local coordinates
        radius = 2.5 * spacing_of(xyz)
        searches = {
            "kNN 16": (lambda: estimate_normals(xyz, 16), o3d.geometry.KDTreeSearchParamKNN(16)),
            "radius": (lambda: estimate_normals_radius(xyz, radius),
                       o3d.geometry.KDTreeSearchParamRadius(radius)),
            "hybrid 30": (lambda: estimate_normals_radius(xyz, radius, max_nn=30),
                          o3d.geometry.KDTreeSearchParamHybrid(radius, 30)),
        }
        # points with fewer than 3 neighbours in the radius have no plane of their own: ours
        # takes their 8 nearest points' plane, Open3D leaves them as they were (+z)
        from scipy.spatial import cKDTree

        sparse = cKDTree(xyz).query_ball_point(xyz, radius, return_length=True) < 3
        for name, (ours, search) in searches.items():
            seconds, got = _timed({"open3d": lambda s=search: open3d_normals(xyz, s),
                                    "ours": ours}, repeats)
            a = angles(got["ours"], got["open3d"])
            planes = a if name.startswith("kNN") else a[~sparse]
            said = (f"{np.median(planes):.4f} / {np.quantile(planes, 0.999):.4f} deg (p50 / "
                    f"p99.9), {np.mean(planes > 1.0):.3%} > 1 deg")
            if not name.startswith("kNN"):
                plus_z = np.mean(np.abs(got["open3d"][sparse][:, 2]) == 1.0) if sparse.any() else 1
                said += (f"; {np.mean(sparse):.2%} of points with < 3 neighbours left out "
                         f"({plus_z:.0%} of them +z in Open3D)")
            rows.append({"what": f"normals {name}, {block}", "points": len(xyz),
                         "radius": round(radius, 4) if not name.startswith("kNN") else None,
                         "open3d_s": round(seconds["open3d"], 3),
                         "ours_s": round(seconds["ours"], 3),
                         "ratio": round(seconds["ours"] / seconds["open3d"], 2),
                         "agreement": said})
    return rows


def tangent_row(repeats: int) -> dict:
    import open3d as o3d

    mesh = read_mesh(BUNNY)
    corners = mesh.vertices[mesh.triangles]
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    truth = np.zeros_like(mesh.vertices)
    for c in range(3):
        np.add.at(truth, mesh.triangles[:, c], face)
    known = np.linalg.norm(truth, axis=1) > 0
    normals = estimate_normals(mesh.vertices, 16)

    def theirs():
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mesh.vertices))
        cloud.normals = o3d.utility.Vector3dVector(normals)
        cloud.orient_normals_consistent_tangent_plane(16)
        return np.asarray(cloud.normals)

    seconds, got = _timed({"open3d": theirs, "ours": lambda: orient_consistent_tangent_planes(
        mesh.vertices, normals, 16)}, repeats)
    share = {n: float(np.mean((v[known] * truth[known]).sum(axis=1) > 0)) for n, v in got.items()}
    return {"what": "tangent planes k=16, bunny", "points": int(mesh.n_vertices),
            "open3d_s": round(seconds["open3d"], 3), "ours_s": round(seconds["ours"], 3),
            "ratio": round(seconds["ours"] / seconds["open3d"], 2),
            "agreement": f"outwards: ours {share['ours']:.2%}, Open3D {share['open3d']:.2%}"}


def terrain(n: int = 1000, seed: int = 1) -> Mesh:
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n + 1) * 0.5, np.arange(n + 1) * 0.5)
    z = 3 * np.sin(x / 20) * np.cos(y / 15) + rng.normal(0, 0.05, x.shape)
    vertices = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    return Mesh(vertices, np.r_[np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]])


def distance_row(repeats: int) -> dict:
    import open3d as o3d

    mesh = terrain()
    rng = np.random.default_rng(2)
    points = mesh.vertices[rng.integers(0, mesh.n_vertices, 200_000)] \
        + rng.normal(0, 0.1, (200_000, 3))

    def theirs():  # the scene built each time, as each evaluation must
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
        return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()

    seconds, got = _timed({"open3d": theirs,
                            "ours": lambda: point_to_mesh_distances(mesh, points)}, repeats)
    gap = float(np.abs(got["ours"] - got["open3d"]).max())
    return {"what": f"distances to {mesh.n_triangles:,} triangles", "points": len(points),
            "open3d_s": round(seconds["open3d"], 3), "ours_s": round(seconds["ours"], 3),
            "ratio": round(seconds["ours"] / seconds["open3d"], 2),
            "agreement": f"largest difference {gap:.1e} m (Open3D in float32)"}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=RESULTS)
    args = ap.parse_args(argv)
    rows = normals_rows(args.repeats)
    rows.append(tangent_row(args.repeats))
    rows.append(distance_row(args.repeats))
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    write_json(args.json, rows)
    print(f"{'what':<40} {'points':>9} {'Open3D s':>9} {'ours s':>9} {'ours/O3D':>9}  agreement")
    for r in rows:
        print(f"{r['what']:<40} {r['points']:>9,} {r['open3d_s']:>9} {r['ours_s']:>9} "
              f"{r['ratio']:>9}  {r['agreement']}")

if __name__ == "__main__":
    main()
