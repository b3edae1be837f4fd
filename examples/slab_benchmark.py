"""Slab benchmark: Kazhdan and Hoppe's distributed screened Poisson, N slabs against one.

Not mpirecon's pipeline: this measures the solver that docs/seams.md names as the way to the
seam target (open edges near a seam at most 1.1x the single mesh's), on the same example block
and with the same measures as examples/seam_benchmark.py. For each slab count it runs
PoissonReconServer with that many PoissonReconClient processes on this machine (built by
scripts/build_poissonrecon.sh), then on the merged mesh, trimmed by the same density quantile
as mpirecon's default: open boundary edges within 0.5 m of the slab boundaries against the
one-slab mesh's count near the same lines, non-manifold edges, and the distance between the two
meshes in cell widths. Prints a table and writes JSON.

    python examples/slab_benchmark.py [--store S.h5] [--slabs 2,3,4] [--depth 10]
        [--trim-quantile 0.02] [--json out/slabs.json]

The points' normals are mpirecon's default (PCA over 16 neighbours, oriented to +z), over the
whole block at once. Server and clients run single-threaded, so that runs repeat exactly.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from mpirecon.grid import Box  # noqa: E402
from mpirecon.mesh import Mesh, drop_vertices, edge_manifold  # noqa: E402
from mpirecon.store import StoreReader, read_meta  # noqa: E402
from benchlib import example_store, print_table, seam_comparison, write_json  # noqa: E402

BIN = os.path.join(REPO, "build", "poissonrecon")
PARTITION_DEPTH = 5   # the server's default --pDepth: the slabs are multiples of 1/32 of its cube
SCALE = 1.1           # the server's default --scale: its cube is 1.1 times the largest extent
# One thread per process: with threads the solver's sums run in another order each time and
# the counts near a boundary move by a few edges between runs; serial, every run is the same.
# (--parallel 2 is "none" in a build with OpenMP, as build_poissonrecon.sh makes it.)
SERIAL = ("--parallel", "2")


def write_points_ply(path: str, xyz: np.ndarray, normals: np.ndarray) -> None:
    """Binary PLY of float32 positions (relative: the caller subtracts an origin) and normals."""
    names = ("x", "y", "z", "nx", "ny", "nz")
    rows = np.empty(len(xyz), dtype=[(n, "<f4") for n in names])
    for i, n in enumerate(names):
        rows[n] = (xyz if i < 3 else normals)[:, i % 3]
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(rows)}\n"
              + "".join(f"property float {n}\n" for n in names) + "end_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(rows.tobytes())


def read_polygon_ply(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The server's output: float32 x, y, z and density ('value') per vertex, then polygons
    (int32 count and indices). Returns vertices, densities and the polygons fanned into
    triangles (a fan keeps every polygon edge, so open-edge counts are the polygon mesh's)."""
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    vertex_props = []
    counts = {}
    element = None
    for line in header:
        words = line.split()
        if words[:1] == ["element"]:
            element = words[1]
            counts[element] = int(words[2])
        elif words[:1] == ["property"] and element == "vertex":
            if words[1] != "float":
                raise ValueError(f"{path}: vertex property {line!r} is not float")
            vertex_props.append(words[-1])
    if vertex_props != ["x", "y", "z", "value"]:
        raise ValueError(f"{path}: vertex properties {vertex_props}, expected x y z value")
    nv, nf = counts["vertex"], counts.get("face", 0)
    vertex = np.frombuffer(data, dtype="<f4", count=nv * 4, offset=end).reshape(nv, 4)
    ints = np.frombuffer(data, dtype="<i4", offset=end + nv * 16)
    triangles = fan_triangles(ints, nf)
    return vertex[:, :3].astype(np.float64), vertex[:, 3].astype(np.float64), triangles


def fan_triangles(ints: np.ndarray, n_polygons: int) -> np.ndarray:
    """Polygons stored as [count, i0, i1, ...] one after another, fanned from their first
    corner: (i0, i1, i2), (i0, i2, i3), ..."""
    starts = np.zeros(n_polygons, dtype=np.int64)
    sizes = np.zeros(n_polygons, dtype=np.int64)
    at = 0
    for k in range(n_polygons):
        n = int(ints[at])
        starts[k], sizes[k] = at + 1, n
        at += 1 + n
    if (sizes < 3).any():
        raise ValueError("a polygon with fewer than 3 corners")
    out = []
    for n in np.unique(sizes):
        first = starts[sizes == n]
        for j in range(1, n - 1):
            out.append(np.stack([ints[first], ints[first + j], ints[first + j + 1]], axis=1))
    return np.concatenate(out).astype(np.int64) if out else np.zeros((0, 3), np.int64)


def slab_boundaries(server_log: str, lo: np.ndarray, hi: np.ndarray) -> list[float]:
    """x of the boundaries between slabs, from the server's first 'Range[ i ]: [ a , b )' block
    (slab units, without padding) and its cube (centred on the points' box, SCALE times its
    largest extent, cut into 2^PARTITION_DEPTH slabs along x). Checked against the server's
    --keepSeparate output on the example block: the two slab meshes meet at this x."""
    ranges = [(int(a), int(b)) for _, a, b in
              re.findall(r"Range\[ (\d+) \]: \[ (\d+) , (\d+) \)", server_log)]
    clients = int(re.search(r"Connected to process: \d+ / (\d+)", server_log).group(1))
    unpadded = ranges[:clients]
    side = SCALE * float(np.max(hi - lo))
    x0 = (lo[0] + hi[0]) / 2 - side / 2
    return [x0 + b * side / 2 ** PARTITION_DEPTH for _, b in unpadded[:-1]]


def run_slabs(points: str, out: str, slabs: int, depth: int, port: int) -> tuple[float, str]:
    """Server and clients on this machine; returns seconds and the server's log."""
    tmp = tempfile.mkdtemp(prefix="slabs-", dir=os.path.dirname(out))
    server = subprocess.Popen([os.path.join(BIN, "PoissonReconServer"), "--in", points,
                               "--tempDir", tmp, "--out", out, "--count", str(slabs),
                               "--port", str(port), "--depth", str(depth), "--alignDir", "0",
                               "--density", "--verbose", "2", *SERIAL],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.perf_counter()
    head = []  # the clients connect once the server says where it listens
    while not head or not head[-1].startswith("Server Address"):
        line = server.stdout.readline()
        if not line:
            raise RuntimeError(f"the server stopped before listening: {''.join(head)[-3000:]}")
        head.append(line)
    clients = [subprocess.Popen([os.path.join(BIN, "PoissonReconClient"), "--port", str(port),
                                 *SERIAL],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
               for _ in range(slabs)]
    try:
        rest, _ = server.communicate(timeout=1800)
        log = "".join(head) + rest
        for c in clients:
            _, err = c.communicate(timeout=60)
            if c.returncode != 0:
                raise RuntimeError(f"a client failed ({c.returncode}): {err[-2000:]}")
    finally:  # a client that died leaves the server waiting, and the other way round
        for proc in (server, *clients):
            if proc.poll() is None:
                proc.kill()
    if server.returncode != 0 or not os.path.exists(out):
        raise RuntimeError(f"the server failed ({server.returncode}): {log[-3000:]}")
    return time.perf_counter() - t0, log


def trimmed(path: str, origin: np.ndarray, quantile: float) -> Mesh:
    """The server's mesh back in store coordinates, trimmed as mpirecon trims Poisson: the
    vertices below the density quantile go, then triangles at non-manifold edges."""
    vertices, density, triangles = read_polygon_ply(path)
    mesh = Mesh(vertices + origin, triangles)
    mesh = drop_vertices(mesh, density >= np.quantile(density, quantile))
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
    for exe in ("PoissonReconServer", "PoissonReconClient"):
        if not os.access(os.path.join(BIN, exe), os.X_OK):
            sys.exit(f"{exe} not built: run bash scripts/build_poissonrecon.sh first")
    from mpirecon.config import NormalsConfig
    from mpirecon.normals import estimate_normals, orient_towards_direction

    work = tempfile.mkdtemp(prefix="mpirecon-slabs-")
    store = args.store or example_store(work)
    meta = read_meta(store)
    with StoreReader(meta) as reader:
        xyz = reader.read_box(Box(*meta.bbox_xy, True, True)).xyz
    normals = orient_towards_direction(estimate_normals(xyz, NormalsConfig().k,
                                                        workers=os.cpu_count() or 1))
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
