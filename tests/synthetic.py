"""Synthetic aerial surveys for tests: ground with a few box buildings, sampled at random like
a LiDAR scan (about one point per square metre unless told), and the duplicates that real
surveys carry (issue 18: exact copies, points a coordinate step from another, points at the
same x-y at another height)."""

from __future__ import annotations

import numpy as np

# (x0, y0, x1, y1, height): box buildings on the ground
BUILDINGS = ((20, 20, 50, 45, 12.0), (70, 30, 95, 70, 20.0), (30, 70, 55, 95, 8.0),
             (110, 15, 140, 40, 15.0), (105, 75, 130, 100, 10.0))


def ground(x, y):
    return 0.02 * x + 0.01 * y + 0.3 * np.sin(x / 9.0) * np.cos(y / 13.0)


def survey(size=(150.0, 110.0), density=1.0, seed=0, buildings=BUILDINGS) -> np.ndarray:
    """Points of ground and roofs seen from above (random x-y at ``density`` per m^2), and of
    the buildings' walls (random along the wall and in height, at the same density)."""
    rng = np.random.default_rng(seed)
    w, h = size
    n = rng.poisson(density * w * h)
    x, y = rng.uniform(0, w, n), rng.uniform(0, h, n)
    z = ground(x, y)
    for x0, y0, x1, y1, height in buildings:
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        z[inside] = ground(x0, y0) + height
    parts = [np.column_stack([x, y, z + rng.normal(0, 0.03, n)])]
    for x0, y0, x1, y1, height in buildings:
        base = ground(x0, y0)
        for (ax, ay), (bx, by) in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)),
                                   ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))):
            length = float(np.hypot(bx - ax, by - ay))
            m = rng.poisson(density * length * height * 0.5)  # walls are seen obliquely
            t = rng.uniform(0, 1, m)
            parts.append(np.column_stack([ax + t * (bx - ax), ay + t * (by - ay),
                                          base + rng.uniform(0, height, m)]))
    return np.concatenate(parts)


def with_duplicates(xyz: np.ndarray, share: float, kind: str, seed=1, step=0.01) -> np.ndarray:
    """``xyz`` with extra points making ``share`` of the result: ``exact`` copies of a point,
    ``near`` ones ``step`` from a point in a random direction, or ``z`` ones at the same x-y
    ``step`` above or below (a coordinate step: 1 cm)."""
    if share <= 0:
        return xyz
    rng = np.random.default_rng(seed)
    m = int(round(len(xyz) * share / (1 - share)))
    extra = xyz[rng.integers(0, len(xyz), m)].copy()
    if kind == "near":
        direction = rng.normal(size=(m, 3))
        extra += step * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    elif kind == "z":
        extra[:, 2] += step * rng.choice([-1.0, 1.0], m)
    elif kind != "exact":
        raise ValueError(kind)
    out = np.concatenate([xyz, extra])
    return out[rng.permutation(len(out))]


def partition_counts(kind: str, partitions: int, points: float = 1.18e9,
                     seed: int = 0) -> np.ndarray:
    """Points per partition along the solver's slab axis, as its server's load balance sees
    them, for ``points`` in all: ``smooth`` (a survey that fills the cube's width, its
    density rolling by 30%), ``gapped`` (30% of the width covered, in runs of 16 partitions:
    the rest is the cube's padding and water), ``city`` (blocks of 32 partitions of
    log-normal density, one in ten empty: streets of towers, parks and a river), ``random``
    (uniform small counts) or ``tied`` (three values: many equal slabs)."""
    rng = np.random.default_rng(seed)
    x = np.arange(partitions)
    if kind == "random":
        return rng.integers(0, 21, partitions)
    if kind == "tied":
        return rng.choice([0, 3, 3, 6], partitions)
    if kind == "smooth":
        weight = 1 + 0.3 * np.sin(x / partitions * 6 * np.pi)
    elif kind == "gapped":
        covered = np.repeat(rng.random(-(-partitions // 16)) < 0.3, 16)[:partitions]
        weight = covered * (1 + 0.3 * rng.random(partitions))
    elif kind == "city":
        blocks = np.repeat(rng.random(-(-partitions // 32)) < 0.9, 32)[:partitions]
        weight = blocks * np.exp(rng.normal(0, 0.6, partitions))
    else:
        raise ValueError(f"no such kind of counts: {kind}")
    if not weight.any():
        weight[partitions // 2] = 1.0
    return np.floor(weight / weight.sum() * points).astype(np.int64)
