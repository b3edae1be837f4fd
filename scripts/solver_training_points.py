"""Writes the points that scripts/build_poissonrecon.sh solves once with an instrumented build
of the solver, so that the compiler's profile-guided optimisation (-fprofile-use) sees the
solver's hot loops as mpirecon runs them: a synthetic city block in the solver's unit cube
(rolling ground, flat-roofed buildings with walls, a few scattered points for the density
estimator's sparse end), every point with its unit normal, as the binary PLY of float32 x, y,
z, nx, ny, nz that the server reads (mpirecon/poissonrecon/programs.write_points_ply).

Synthetic on purpose: the build needs no data beside the repository, and the profile only
steers the compiler (which branches are hot, what to inline); the mesh a build gives does not
depend on it.

    python scripts/solver_training_points.py OUT.ply [--points 150000] [--seed 1]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

# the checkout's package (importing it loads neither MPI nor Open3D): the points file as the
# pipeline writes it
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mpirecon.poissonrecon.programs import write_points_ply  # noqa: E402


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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--points", type=int, default=150_000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    write_points_ply(args.out, *block(args.points, args.seed))


if __name__ == "__main__":
    main()
