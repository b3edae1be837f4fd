"""Slab benchmark: Kazhdan and Hoppe's distributed screened Poisson, N slabs against one.

The solver alone, outside mpirecon's pipeline (which runs it with --solver distributed): its
slab boundaries against one slab, on the same example block and with the same measures as
benchmarks/seam_benchmark.py. For each slab count it runs
PoissonReconServer with that many PoissonReconClient processes on this machine (built by
scripts/build_poissonrecon.sh), then on the merged mesh, trimmed by the same density quantile
as mpirecon's default: open boundary edges within 0.5 m of the slab boundaries against the
one-slab mesh's count near the same lines, non-manifold edges, and the distance between the two
meshes in cell widths. Prints a table and writes JSON.

    python benchmarks/slab_benchmark.py [--store S.h5] [--slabs 2,3,4] [--depth 10]
        [--trim-quantile 0.02] [--json benchmarks/results/slab.json]

The points' normals are mpirecon's default (PCA over 16 neighbours, oriented to +z), over the
whole block at once. Server and clients run single-threaded, so that runs repeat exactly.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchlib import (  # noqa: E402
    example_store,
    oriented_points,
    print_table,
    seam_comparison,
    write_json,
)

from mpirecon.config import PoissonConfig  # noqa: E402
from mpirecon.errors import ConfigError  # noqa: E402
from mpirecon.geometry.grid import Box  # noqa: E402
from mpirecon.geometry.mesh import Mesh, drop_vertices  # noqa: E402
from mpirecon.geometry.topology import edge_manifold  # noqa: E402
from mpirecon.poissonrecon.programs import (  # noqa: E402
    client_command,
    find_programs,
    run_solver,
    server_command,
    slab_starts,
    write_points_ply,
)
from mpirecon.poissonrecon.slabmesh import cut_slabs, read_slab_header  # noqa: E402
from mpirecon.poissonrecon.slabs import PARTITION_DEPTH  # noqa: E402

SCALE = 1.1           # the server's default --scale: its cube is 1.1 times the largest extent


def slab_boundaries(server_log: str, lo: np.ndarray, hi: np.ndarray) -> list[float]:
    """x of the boundaries between slabs, from the server's partition log and its cube
    (centred on the points' box, SCALE times its largest extent, cut into 2^PARTITION_DEPTH
    slabs along x). Checked against the server's --keepSeparate output on the example block:
    the two slab meshes meet at this x."""
    side = SCALE * float(np.max(hi - lo))
    x0 = (lo[0] + hi[0]) / 2 - side / 2
    return [x0 + b * side / 2 ** PARTITION_DEPTH for b in slab_starts(server_log)]


def run_slabs(points: str, out: str, slabs: int, depth: int, port: int) -> tuple[float, str]:
    """Server and clients on this machine, one thread each; returns seconds and the server's
    log. (mpirecon's --solver distributed runs them on the ranks: poissonrecon/processes.py.)"""
    server_exe, client_exe = find_programs()
    tmp = tempfile.mkdtemp(prefix="slabs-", dir=os.path.dirname(out))
    pc = PoissonConfig()
    cmd = server_command(server_exe, points, tmp, out, slabs, depth=depth,
                         partition_depth=PARTITION_DEPTH, keep_separate=False,
                         samples_per_node=pc.samples_per_node, point_weight=pc.point_weight,
                         base_depth=pc.full_depth, linear_fit=False, scale=SCALE, port=port,
                         serial=True)
    seconds, log = run_solver(cmd, lambda host, at: [
        client_command(client_exe, host, at, serial=True) for _ in range(slabs)], timeout=1800)
    if not os.path.exists(out):
        raise RuntimeError(f"the server wrote no mesh: {log[-3000:]}")
    return seconds, log


def trimmed(path: str, origin: np.ndarray, quantile: float) -> Mesh:
    """The server's mesh back in store coordinates, trimmed as mpirecon trims Poisson: the
    vertices below the density quantile go, then triangles at non-manifold edges."""
    everywhere = Box(-np.inf, -np.inf, np.inf, np.inf)
    (whole,) = cut_slabs([read_slab_header(path)], [0], [everywhere], np.zeros(3))
    mesh = Mesh(np.asarray(whole.vertices, dtype=np.float64) + origin, whole.triangles)
    mesh = drop_vertices(mesh, whole.densities >= np.quantile(whole.densities, quantile))
    return edge_manifold(mesh)[0]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", default=None, help="point store (default: ingest the example)")
    p.add_argument("--slabs", default="2,3,4")
    p.add_argument("--depth", type=int, default=10)
    p.add_argument("--trim-quantile", type=float, default=0.02)
    p.add_argument("--port", type=int, default=50731)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        find_programs()
    except ConfigError as exc:
        sys.exit(str(exc))
    work = tempfile.mkdtemp(prefix="mpirecon-slabs-")
    xyz, normals = oriented_points(args.store or example_store(work))
    origin = xyz.min(axis=0)  # the server sees the points from their lowest corner
    points = os.path.join(work, "points.ply")
    write_points_ply(points, xyz - origin, normals)
    lo, hi = np.zeros(3), xyz.max(axis=0) - origin
    cell = SCALE * float(np.max(hi)) / 2 ** args.depth

    one_path = os.path.join(work, "slabs-1.ply")
    t_one, _ = run_slabs(points, one_path, 1, args.depth, args.port)
    one = trimmed(one_path, origin, args.trim_quantile)
    ymin, ymax = float(xyz[:, 1].min()), float(xyz[:, 1].max())
    rows = []
    for k, n in enumerate(int(s) for s in args.slabs.split(",")):
        path = os.path.join(work, f"slabs-{n}.ply")
        seconds, log = run_slabs(points, path, n, args.depth, args.port + 1 + k)
        xs = [x + origin[0] for x in slab_boundaries(log, lo, hi)]
        seams = np.array([[0, x, ymin, ymax] for x in xs], dtype=float)
        mesh = trimmed(path, origin, args.trim_quantile)
        fig, ref, compared = seam_comparison(mesh, one, seams, cell)
        rows.append({
            "slabs": n, "boundaries_x": [round(x, 3) for x in xs], "cell": round(cell, 4),
            "seconds": round(seconds, 1), "one_slab_seconds": round(t_one, 1), **fig,
            "one_slab_boundary_edges": ref["boundary_edges"],
            "one_slab_boundary_edges_near_seams": ref["boundary_edges_near_seams"],
            "one_slab_non_manifold_edges": ref["non_manifold_edges"], **compared,
        })
    print(f"one slab: {one.n_triangles} triangles, {t_one:.1f} s, depth {args.depth} "
          f"(cell {cell:.3f} m), trim quantile {args.trim_quantile}")
    head = ["slabs", "near_seams", "one_slab", "ratio", "open_all", "one_all", "nonmanif",
            "dist_mean", "dist_p95", "seconds"]
    print_table(head, [[r["slabs"], r["boundary_edges_near_seams"],
                        r["one_slab_boundary_edges_near_seams"], r["near_seam_ratio"],
                        r["boundary_edges"], r["one_slab_boundary_edges"],
                        r["non_manifold_edges"], r["distance_mean_cells"],
                        r["distance_p95_cells"], r["seconds"]] for r in rows])
    write_json(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
