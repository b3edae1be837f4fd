"""The obvious alternative to mpirecon on one machine, as a user would write it: one Python
process that reads the LAS/LAZ tiles, estimates kNN normals, runs Open3D's screened Poisson
over the whole cloud with N threads, trims the 2% least dense vertices and writes a PLY.
benchmarks/speed_benchmark.py runs it beside `mpirun -n 2 mpirecon reconstruct`.

    python benchmarks/single_process.py TILE.laz ... -o MESH.ply [--depth 10] [--threads 2]
"""

from __future__ import annotations

import argparse
import time

import laspy
import numpy as np
import open3d as o3d


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tiles", nargs="+")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--depth", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--neighbours", type=int, default=16)
    ap.add_argument("--trim", type=float, default=0.02, help="density quantile removed")
    args = ap.parse_args(argv)
    began = time.perf_counter()
    xyz = np.concatenate([np.stack([f.x, f.y, f.z], axis=1).astype(np.float64)
                          for f in map(laspy.read, args.tiles)])
    origin = xyz.min(axis=0)  # Open3D computes in float64, but keep the numbers small
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz - origin))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(args.neighbours))
    cloud.orient_normals_to_align_with_direction([0.0, 0.0, 1.0])  # aerial: the sensor above
    mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        cloud, depth=args.depth, n_threads=args.threads)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, args.trim))
    mesh.translate(origin)
    o3d.io.write_triangle_mesh(args.output, mesh)
    print(f"{len(xyz)} points, {len(mesh.triangles)} triangles in "
          f"{time.perf_counter() - began:.1f} s")


if __name__ == "__main__":
    main()
