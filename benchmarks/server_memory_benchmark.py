"""What the distributed solve's server holds: its peak memory against the partition depth and
the number of slabs, on a synthetic terrain that fills its cube's x-y extent (the worst case
of an aerial survey: every partition cell of the cube's footprint crossed by the surface), or
a strip of it (--breadth) that crosses fewer.

    python benchmarks/server_memory_benchmark.py [--cases 6:2,8:2,9:2,9:16,...] [--depth 11]
        [--side 1000] [--breadth 1000] [--spacing 1.0] [--against DIR]
        [--json PATH]

Each case P:S runs PoissonReconServer over 2^P partitions with S slabs, and two clients that
solve S/2 slabs each (--multi), one thread each, the way mpirecon runs them. The server's peak
is its maximum resident set (GNU time's %M). The server solves the coarse system that every
slab shares, over the whole cube, down to the partition depth: the table shows how that grows,
and a least-squares fit of its peak to the partition cells the surface crosses
(``covered_partition_cells``) alone. planning/costmodel.py's server model (fitted by
benchmarks/fit_cost_model.py on these rows, those of patch level 3) adds a part per covered
cell over the slabs; a server of an earlier level also grew as slabs x 4^P.

--against DIR runs each case a second time, right after, with the programs in DIR (another
build, e.g. of an earlier patch level of scripts/patch_poissonrecon.py), and prints both
servers' peaks side by side and whether the two wrote the same slab meshes, byte for byte.

The rows go to benchmarks/results/server_memory_terrain.json, or _strip.json with a
--breadth below --side, unless --json says otherwise.

Not part of the test suite: about a minute per case on a 2-core machine.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import os
import subprocess
import sys
import tempfile

import numpy as np
from benchlib import REPO, print_table, write_json

sys.path.insert(0, REPO)

from mpirecon.config import PoissonConfig  # noqa: E402
from mpirecon.poissonrecon.programs import (  # noqa: E402
    TOKEN_ENV,
    client_command,
    find_programs,
    patch_level,
    run_solver,
    server_command,
    write_points_ply,
)

MB = 1e6


def terrain(side: float, spacing: float, breadth: float | None = None,
            seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on a jittered grid over side x breadth metres (a square by default) with rolling
    relief (tens of metres of wavelength, a few metres high) and their exact normals."""
    rng = np.random.default_rng(seed)
    n = int(side / spacing)
    gx, gy = np.meshgrid(np.arange(n) * spacing,
                         np.arange(int((breadth or side) / spacing)) * spacing)
    x = gx.ravel() + rng.uniform(0, spacing, gx.size)
    y = gy.ravel() + rng.uniform(0, spacing, gy.size)
    z = 3.0 * np.sin(x / 37.0) * np.cos(y / 23.0) + 1.5 * np.sin((x + y) / 11.0)
    dzdx = 3.0 / 37.0 * np.cos(x / 37.0) * np.cos(y / 23.0) + 1.5 / 11.0 * np.cos((x + y) / 11.0)
    dzdy = -3.0 / 23.0 * np.sin(x / 37.0) * np.sin(y / 23.0) + 1.5 / 11.0 * np.cos((x + y) / 11.0)
    normals = np.column_stack([-dzdx, -dzdy, np.ones_like(x)])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    return np.column_stack([x, y, z]).astype(np.float32), normals.astype(np.float32)


def covered_partition_cells(xyz: np.ndarray, partition_depth: int, scale: float) -> int:
    """The x-y cells of the solver's cube at the partition depth that hold points (the cube:
    centred on the points' box, ``scale`` times its largest extent)."""
    lo, hi = xyz.min(axis=0).astype(float), xyz.max(axis=0).astype(float)
    side = scale * float(np.max(hi - lo))
    corner = (lo + hi) / 2 - side / 2
    step = side / 2 ** partition_depth
    cells = np.floor((xyz[:, :2] - corner[:2]) / step).astype(np.int64)
    return int(len(np.unique(cells[:, 0] * (1 << 32) + cells[:, 1])))


def timed(cmd: list[str], out: str) -> list[str]:
    """``cmd`` under GNU time, its maximum resident set (kB) written to ``out``."""
    return ["/usr/bin/time", "-f", "%M", "-o", out, *cmd]


def mesh_digest(folder: str) -> str:
    """One SHA-256 over the slab meshes the server wrote (their names and bytes, in order)."""
    digest = hashlib.sha256()
    for name in sorted(n for n in os.listdir(folder) if n.startswith("mesh")):
        digest.update(name.encode())
        with open(os.path.join(folder, name), "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def run_case(points: str, work: str, partition_depth: int, slabs: int, depth: int,
             scale: float, programs: tuple[str, str] | None = None) -> dict:
    """One case with this checkout's programs, or with ``programs`` (server, client)."""
    server_exe, client_exe = programs or find_programs()
    tmp = tempfile.mkdtemp(prefix=f"server-{partition_depth}-{slabs}-", dir=work)
    pc = PoissonConfig()
    env = dict(os.environ, OMP_NUM_THREADS="1", **{TOKEN_ENV: "benchmark"})
    peaks = [os.path.join(tmp, f"peak{i}") for i in range(3)]
    cmd = server_command(server_exe, points, tmp, os.path.join(tmp, "mesh"), slabs, depth=depth,
                         partition_depth=partition_depth, samples_per_node=pc.samples_per_node,
                         point_weight=pc.point_weight, base_depth=pc.full_depth,
                         linear_fit=False, scale=scale, serial=True)
    shares = [n for n in (len(range(i, slabs, 2)) for i in range(2)) if n]
    seconds, _ = run_solver(timed(cmd, peaks[0]), lambda host, port: [
        timed(client_command(client_exe, host, port, slabs=n, serial=True), peaks[1 + i])
        for i, n in enumerate(shares)], env=env)
    kb = [int(open(p).read().split()[-1]) for p in peaks[:1 + len(shares)]]
    digest = mesh_digest(tmp)
    subprocess.run(["rm", "-rf", tmp])
    return {"partition_depth": partition_depth, "slabs": slabs, "depth": depth,
            "seconds": round(seconds, 1), "server_peak_mb": round(kb[0] * 1e3 / MB),
            "client_peaks_mb": [round(k * 1e3 / MB) for k in kb[1:]], "mesh_sha256": digest}


def fit(rows: list[dict]) -> dict:
    """server = base + a x covered partition cells, by least squares."""
    cells = np.array([r["covered_partition_cells"] for r in rows], float)
    y = np.array([r["server_peak_mb"] * MB for r in rows])
    a = np.column_stack([np.ones_like(cells), cells])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    for r, pred in zip(rows, a @ coef):
        r["fit_mb"] = round(pred / MB)
        r["fit_error"] = round(pred / (r["server_peak_mb"] * MB) - 1, 3)
    return {"base_bytes": round(coef[0]), "per_partition_cell_bytes": round(coef[1], 1),
            "worst_error": max(abs(r["fit_error"]) for r in rows)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default="6:2,7:2,8:2,9:2,10:2,9:8,9:32,10:32",
                   help="partition depth:slabs, comma separated")
    p.add_argument("--depth", type=int, default=11, help="the reconstruction depth")
    p.add_argument("--side", type=float, default=1000.0, help="the terrain's side, metres")
    p.add_argument("--breadth", type=float, default=None,
                   help="the terrain's extent in y, metres (default: --side): a strip covers "
                        "fewer of its cube's x-y cells, which tells the part per covered cell "
                        "from the part per cell of the cross-section")
    p.add_argument("--spacing", type=float, default=1.0, help="the points' spacing, metres")
    p.add_argument("--scale", type=float, default=1.1, help="the solver's cube / the extent")
    p.add_argument("--against", default=None, metavar="DIR",
                   help="also run each case, right after, with the PoissonReconServer and "
                        "PoissonReconClient in DIR (another build: an earlier patch level), "
                        "and compare the two servers' peaks and meshes")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    against = None
    if args.against:
        against = tuple(os.path.join(args.against, exe)
                        for exe in ("PoissonReconServer", "PoissonReconClient"))
        stamp = os.path.join(args.against, "MPIRECON_PATCH")
        against_level = open(stamp).read().strip() if os.path.exists(stamp) else "no stamp"
        print(f"against {args.against} ({against_level})", flush=True)
    work = tempfile.mkdtemp(prefix="mpirecon-server-")
    breadth = args.breadth or args.side
    xyz, normals = terrain(args.side, args.spacing, breadth)
    points = os.path.join(work, "points.ply")
    write_points_ply(points, xyz, normals)
    print(f"{len(xyz):,} points over {args.side:g} m x {breadth:g} m", flush=True)
    rows = []
    for case in args.cases.split(","):
        pdepth, slabs = map(int, case.split(":"))
        row = run_case(points, work, pdepth, slabs, args.depth, args.scale)
        row["covered_partition_cells"] = covered_partition_cells(xyz, pdepth, args.scale)
        if against:
            other = run_case(points, work, pdepth, slabs, args.depth, args.scale, against)
            row["against"] = {k: other[k] for k in ("server_peak_mb", "client_peaks_mb",
                                                    "seconds", "mesh_sha256")}
            row["same_mesh"] = other["mesh_sha256"] == row["mesh_sha256"]
        rows.append(row)
        print(row, flush=True)
    subprocess.run(["rm", "-rf", work])
    model = fit(rows)
    print_table(["pDepth", "slabs", "cells@pDepth", "server_MB", "fit_MB", "err", "clients_MB",
                 "s"],
                [[r["partition_depth"], r["slabs"], r["covered_partition_cells"],
                  r["server_peak_mb"], r["fit_mb"], f"{r['fit_error']:+.0%}",
                  "/".join(map(str, r["client_peaks_mb"])), r["seconds"]] for r in rows])
    print(f"least squares: server = {model['base_bytes'] / MB:.0f} MB + "
          f"{model['per_partition_cell_bytes']:.0f} B x covered partition cells "
          f"(worst error {model['worst_error']:.0%})")
    if against:
        print_table(["pDepth", "slabs", "server_MB", "against_MB", "ratio", "s", "against_s",
                     "same mesh"],
                    [[r["partition_depth"], r["slabs"], r["server_peak_mb"],
                      r["against"]["server_peak_mb"],
                      f"{r['server_peak_mb'] / r['against']['server_peak_mb']:.2f}",
                      r["seconds"], r["against"]["seconds"],
                      "yes" if r["same_mesh"] else "NO"] for r in rows])
    shape = "strip" if breadth < args.side else "terrain"
    path = args.json or os.path.join(REPO, "benchmarks", "results", f"server_memory_{shape}.json")
    write_json(path, {"points": len(xyz), "side_m": args.side, "breadth_m": breadth,
                      "depth": args.depth,
                      "patch_level": patch_level(os.path.dirname(find_programs()[0])),
                      "against": args.against and against_level,
                      "measured": datetime.date.today().isoformat(),
                      "rows": rows, "fit": model})


if __name__ == "__main__":
    main()
