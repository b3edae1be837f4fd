"""Ingest benchmark: a large input made by tiling the Montpellier block, ingested on 1 and 2
ranks, then read by a 4x4 reconstruction on 2 ranks.

Makes COPIES shifted copies of the six example tiles (each copy jittered by 1 cm, so no two
points coincide), written as one LAZ file per copy, at least 20 million points by default.
Prints points per second and peak RSS per rank for each ingest, checks that the two stores are
identical, and prints the bytes each rank read during the reconstruction against its share of
the points times the overlap factor. Writes JSON. Not part of the test suite.

    python benchmarks/ingest_benchmark.py [--copies 50] [--batch 1000000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
import time

import numpy as np
from benchlib import EXAMPLE_TILES, REPO, run_mpirecon


def make_input(folder: str, copies: int, columns: int | None = None,
               mirrored: bool = False, keep: float = 1.0) -> tuple[list[str], int]:
    """One LAZ per copy of the block: copy k sits (k mod columns) blocks east and
    (k // columns) blocks north (by default one row: a city a block wide and `copies` blocks
    long), jittered by 1 cm, with the source tiles' attributes and CRS. ``mirrored``: every
    other column and row turned over, so that neighbouring copies meet edge to its own edge
    and the city has no seams between copies (where unlike edges meet, the surface steps,
    and a slab that holds such a seam holds more surface than its points say). ``keep``: the
    share of the block's points each copy keeps (a random one, the same in every copy): a
    sparser survey."""
    import laspy

    blocks = [laspy.read(t) for t in EXAMPLE_TILES]
    first = blocks[0].header
    fields = ["intensity", "return_number", "classification", "red", "green", "blue"]
    data = {f: np.concatenate([np.asarray(b[f]) for b in blocks]) for f in fields}
    x = np.concatenate([np.asarray(b.x) for b in blocks])
    y = np.concatenate([np.asarray(b.y) for b in blocks])
    z = np.concatenate([np.asarray(b.z) for b in blocks])
    width, height = float(x.max() - x.min()), float(y.max() - y.min())
    columns = columns or copies
    rng = np.random.default_rng(0)
    if keep < 1.0:
        kept = np.sort(rng.choice(len(x), size=max(1, round(keep * len(x))), replace=False))
        x, y, z, data = x[kept], y[kept], z[kept], {f: v[kept] for f, v in data.items()}
    paths = []
    for k in range(copies):
        dx, dy = (k % columns) * width, (k // columns) * height
        header = laspy.LasHeader(point_format=first.point_format.id, version=first.version)
        header.scales = first.scales
        header.offsets = np.array([x.min() + dx, y.min() + dy, z.min()])
        header.vlrs.extend(v for v in first.vlrs if getattr(v, "record_id", None) == 2112)
        las = laspy.LasData(header)
        flip_x, flip_y = mirrored and (k % columns) % 2 == 1, mirrored and (k // columns) % 2 == 1
        xs = x.min() + x.max() - x if flip_x else x
        ys = y.min() + y.max() - y if flip_y else y
        las.x = xs + dx + rng.normal(0, 0.01, len(x))
        las.y = ys + dy + rng.normal(0, 0.01, len(y))
        las.z = z
        for f in fields:
            las[f] = data[f]
        path = os.path.join(folder, f"block{k:03d}.laz")
        las.write(path)
        paths.append(path)
    return paths, copies * len(x)


def same_store(a: str, b: str) -> bool:
    import h5py

    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        names = []
        fa.visit(names.append)
        for name in names:
            if isinstance(fa[name], h5py.Dataset) and not np.array_equal(fa[name][...],
                                                                        fb[name][...]):
                return False
        attrs = [k for k in fa.attrs if k != "sources"]  # sources name the same files
        return all(np.array_equal(fa.attrs[k], fb.attrs[k]) for k in attrs)


def point_bytes(store: str) -> int:
    """Bytes per point over every dataset under /points (what a rank reads per point)."""
    import h5py

    with h5py.File(store, "r") as f:
        return sum(ds.dtype.itemsize * int(np.prod(ds.shape[1:])) for ds in f["points"].values())


def ingest(paths, store, ranks, batch):
    t0 = time.perf_counter()
    proc = run_mpirecon(ranks, "-v", "ingest", *paths, "-o", store, "--batch", batch,
                        capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(proc.stderr[-3000:])
    peaks = [int(m) for m in re.findall(r"peak RSS (\d+) MB", proc.stderr)]
    return seconds, peaks


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--copies", type=int, default=50, help="copies of the 405,937-point block")
    p.add_argument("--batch", type=int, default=1_000_000)
    p.add_argument("--keep", default=None, help="keep the inputs and stores in this folder")
    p.add_argument("--json", default=os.path.join(REPO, "out", "ingest-benchmark.json"))
    args = p.parse_args(argv)
    work = args.keep or tempfile.mkdtemp(prefix="mpirecon-ingest-")
    os.makedirs(work, exist_ok=True)
    try:
        t0 = time.perf_counter()
        paths, total = make_input(work, args.copies)
        print(f"input: {len(paths)} LAZ files, {total:,} points, "
              f"{sum(os.path.getsize(f) for f in paths) / 1e6:.0f} MB "
              f"(made in {time.perf_counter() - t0:.0f} s)")
        rows, stores = [], {}
        for ranks in (1, 2):
            store = os.path.join(work, f"city-{ranks}.h5")
            seconds, peaks = ingest(paths, store, ranks, args.batch)
            stores[ranks] = store
            rows.append({"ranks": ranks, "seconds": round(seconds, 1),
                         "points_per_second": round(total / seconds),
                         "peak_rss_mb_per_rank": peaks})
            print(f"ingest on {ranks} rank(s): {seconds:.1f} s, {total / seconds:,.0f} points/s, "
                  f"peak RSS per rank {peaks} MB")
        identical = same_store(stores[1], stores[2])
        print(f"1-rank and 2-rank stores identical (every dataset and attribute): {identical}")
        report_path = os.path.join(work, "recon.json")
        run_mpirecon(2, "-q", "reconstruct", stores[2], "-o", os.path.join(work, "city.ply"),
                     "--grid", "4x4", "--depth", "6", "--threads", 1, "--report", report_path,
                     # one read per chunk (the distributed solve reads each twice: once for
                     # the solve's points, once to trim its cut: docs/seams.md)
                     "--solver", "open3d", check=True)
        report = json.load(open(report_path))
        reads = []
        for r in report["ranks"]:
            mine = [c for c in report["chunks"] if c["rank"] == r["rank"]]
            core = sum(c["points"] for c in mine)
            factor = (sum((c["padded"][2] - c["padded"][0]) * (c["padded"][3] - c["padded"][1])
                          for c in mine)
                      / max(sum((c["core"][2] - c["core"][0]) * (c["core"][3] - c["core"][1])
                                for c in mine), 1e-9))
            expected = core * factor * point_bytes(stores[2])
            reads.append({"rank": r["rank"], "bytes_read": r["bytes_read"],
                          "share_points": core, "overlap_factor": round(factor, 3),
                          "ratio_to_share": round(r["bytes_read"] / expected, 3)})
            print(f"rank {r['rank']}: read {r['bytes_read'] / 1e6:.0f} MB for {core:,} core "
                  f"points (overlap factor {factor:.2f}): {r['bytes_read'] / expected:.2f}x its "
                  f"share (store {os.path.getsize(stores[2]) / 1e6:.0f} MB)")
        with open(args.json, "w") as fh:
            json.dump({"points": total, "files": len(paths), "ingest": rows,
                       "identical": identical, "reads": reads}, fh, indent=2)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
