"""The training solves of scripts/build_poissonrecon.sh: an instrumented build of the solver
solves a synthetic city block the way mpirecon runs it, so that the compiler's profile-guided
optimisation (-fprofile-use) sees the solver's hot loops as they run in mpirecon.

The block lies in the solver's unit cube (rolling ground, flat-roofed buildings with walls, a
few scattered points for the density estimator's sparse end), every point with its unit
normal, in the points file the server reads (programs.write_points_ply). It is solved twice,
once serial (one thread, the solver's --parallel 2) and once with two threads, by the command
lines mpirecon gives its processes (programs.server_command and client_command, with
config.PoissonConfig's defaults): 2 slabs over 2^6 partitions, one client solving both
(--multi 2), densities, one mesh file per slab.

Synthetic on purpose: the build needs no data beside the repository, and the profile only
steers the compiler (which branches are hot, what to inline); the mesh a build gives does not
depend on it.

    python scripts/solver_training.py BIN_DIR WORK_DIR [--points 150000] [--seed 1]

BIN_DIR holds the two programs; WORK_DIR gets the points and each solve's logs and meshes.
Exit status 0 when both solves wrote both slab meshes, 1 otherwise (what failed printed).
"""

from __future__ import annotations

import argparse
import os
import secrets
import subprocess
import sys

import numpy as np

# the checkout's package (importing these loads neither MPI nor Open3D): the points file and
# the command lines as the pipeline makes them
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mpirecon.config import PoissonConfig  # noqa: E402
from mpirecon.poissonrecon.programs import (  # noqa: E402
    CLIENT,
    SERVER,
    TOKEN_ENV,
    client_command,
    run_solver,
    server_command,
    write_points_ply,
)
from mpirecon.poissonrecon.slabmesh import slab_path  # noqa: E402
from mpirecon.poissonrecon.slabs import PARTITION_DEPTH  # noqa: E402 (the shallowest used)

DEPTH = 9              # the solve's depth, as a --depth 9 run of the speed benchmark
SLABS = 2
SOLVE_SECONDS = 600    # each solve ends within this


def ground(rng, n):
    """Rolling ground over the block: z from two sines, normals from their gradient."""
    x, y = rng.uniform(0.1, 0.9, n), rng.uniform(0.1, 0.9, n)
    a, f = 0.01, 12.0
    z = 0.3 + a * np.sin(f * x) * np.cos(f * y)
    dzdx, dzdy = a * f * np.cos(f * x) * np.cos(f * y), -a * f * np.sin(f * x) * np.sin(f * y)
    normals = np.column_stack([-dzdx, -dzdy, np.ones(n)])
    return np.column_stack([x, y, z]), normals / np.linalg.norm(normals, axis=1)[:, None]


def building(rng, n, x0, y0, w, d, h, base=0.3):
    """A box of width w, depth d, height h on the ground: its roof and four walls, sampled
    by area, normals outwards."""
    faces = [("roof", w * d), ("x0", d * h), ("x1", d * h), ("y0", w * h), ("y1", w * h)]
    areas = np.array([a for _, a in faces])
    counts = rng.multinomial(n, areas / areas.sum())
    points, normals = [], []
    for (face, _), k in zip(faces, counts):
        u, v = rng.uniform(0, 1, k), rng.uniform(0, 1, k)
        if face == "roof":
            p = np.column_stack([x0 + u * w, y0 + v * d, np.full(k, base + h)])
            nrm = (0, 0, 1)
        elif face in ("x0", "x1"):
            p = np.column_stack([np.full(k, x0 + (w if face == "x1" else 0)), y0 + u * d,
                                 base + v * h])
            nrm = (1 if face == "x1" else -1, 0, 0)
        else:
            p = np.column_stack([x0 + u * w, np.full(k, y0 + (d if face == "y1" else 0)),
                                 base + v * h])
            nrm = (0, 1 if face == "y1" else -1, 0)
        points.append(p)
        normals.append(np.tile(np.asarray(nrm, float), (k, 1)))
    return np.concatenate(points), np.concatenate(normals)


def block(points: int, seed: int):
    """Ground (about half the points), a 4 x 4 block of buildings, and 1% scattered points
    with random normals; positions in (0.1, 0.9) of the unit cube."""
    rng = np.random.default_rng(seed)
    k = points // 100
    per = (points - points // 2 - k) // 16
    parts = [ground(rng, points - 16 * per - k)]  # the rest of the points: exactly ``points``
    for i in range(4):
        for j in range(4):
            w, d = rng.uniform(0.08, 0.15, 2)
            parts.append(building(rng, per, 0.12 + 0.19 * i, 0.12 + 0.19 * j, w, d,
                                  rng.uniform(0.03, 0.2)))
    scattered = rng.normal(size=(k, 3))
    parts.append((np.column_stack([rng.uniform(0.1, 0.9, (k, 2)), rng.uniform(0.3, 0.5, k)]),
                  scattered / np.linalg.norm(scattered, axis=1)[:, None]))
    xyz = np.concatenate([p for p, _ in parts])
    normals = np.concatenate([n for _, n in parts])
    return xyz, normals


def training_solve(bin_dir: str, points: str, run: str, threads: int) -> None:
    """One solve of ``points`` by the programs in ``bin_dir``, its server's log and the
    meshes in ``run``: serial with one thread, else OpenMP with ``threads`` (the server one
    thread, as in a run). RuntimeError (or OSError: no such program) when it fails."""
    os.makedirs(run, exist_ok=True)
    serial = threads == 1
    pc = PoissonConfig()
    mesh = os.path.join(run, "mesh.ply")
    server_cmd = server_command(
        os.path.join(bin_dir, SERVER), points, run, mesh, SLABS, depth=DEPTH,
        partition_depth=PARTITION_DEPTH, samples_per_node=pc.samples_per_node,
        point_weight=pc.point_weight, base_depth=min(pc.full_depth, DEPTH),
        linear_fit=pc.linear_fit, serial=serial)
    token = {TOKEN_ENV: secrets.token_hex(16)}  # the run's secret, sent on each connection
    _, log = run_solver(
        server_cmd, lambda host, port: [client_command(
            os.path.join(bin_dir, CLIENT), "127.0.0.1", port, slabs=SLABS, serial=serial)],
        env=dict(os.environ, OMP_NUM_THREADS="1", **token), timeout=SOLVE_SECONDS,
        client_env=dict(os.environ, OMP_NUM_THREADS=str(threads), **token))
    with open(os.path.join(run, "server.log"), "w") as fh:
        fh.write(log)
    missing = [i for i in range(SLABS) if not os.path.exists(slab_path(mesh, i))]
    if missing:
        raise RuntimeError(f"no mesh for slab {missing[0]}: {log[-2000:]}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bin_dir")
    p.add_argument("work_dir")
    p.add_argument("--points", type=int, default=150_000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    os.makedirs(args.work_dir, exist_ok=True)
    points = os.path.join(args.work_dir, "training.ply")
    write_points_ply(points, *block(args.points, args.seed))
    for name, threads in (("serial", 1), ("threads", 2)):
        run = os.path.join(args.work_dir, f"run-{name}")
        try:
            training_solve(args.bin_dir, points, run, threads)
        except (OSError, RuntimeError, subprocess.TimeoutExpired) as exc:
            print(f"the {name} training solve failed: {exc}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
