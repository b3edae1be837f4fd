"""`mpirecon info STORE.h5`: what a point store holds, from its attributes and cell index."""

from __future__ import annotations

import numpy as np

from ..store.crs import epsg_of
from ..store.format import FORMAT_VERSION, read_cell_offsets, read_meta


def cell_histogram(counts: np.ndarray) -> list[tuple[str, int]]:
    """Cells by how many points they hold: empty, 1-9, 10-99, ... (decades)."""
    rows = [("empty", int((counts == 0).sum()))]
    top = int(counts.max()) if len(counts) else 0
    lo = 1
    while lo <= max(top, 1):
        hi = lo * 10
        rows.append((f"{lo}-{hi - 1}", int(((counts >= lo) & (counts < hi)).sum())))
        lo = hi
    return rows


def crs_line(wkt: str) -> str:
    """The store's coordinate system: its EPSG code where PROJ knows one, and its WKT's head."""
    if not wkt:
        return "(none recorded)"
    epsg = epsg_of(wkt)
    text = " ".join(wkt.split())
    head = text[:160] + (" ..." if len(text) > 160 else "")
    return (f"EPSG:{epsg}  " if epsg else "") + head


def surface_line(meta) -> str:
    """The z range of the store's surfaces, and the isolated points beyond (zrange.py)."""
    if meta.surface_z is None:
        return "surfaces z    not found (a store made before mpirecon found them: ingest again)"
    (lo, hi), (below, above) = meta.surface_z, meta.z_outliers
    return (f"surfaces z    {lo:.3f} .. {hi:.3f}; "
            + (f"{below:,} points isolated below, {above:,} above (birds, multipath, noise): "
               "runs leave them out unless --keep-z-outliers" if below or above
               else "no isolated point beyond"))


def describe(path: str) -> str:
    meta = read_meta(path)
    counts = np.diff(read_cell_offsets(meta))
    b = meta.bbox
    lines = [f"{path}: mpirecon point store, format version {FORMAT_VERSION}",
             f"points        {meta.point_count:,}",
             f"bounding box  x {b[0]:.3f} .. {b[3]:.3f}  ({b[3] - b[0]:.3f})",
             f"              y {b[1]:.3f} .. {b[4]:.3f}  ({b[4] - b[1]:.3f})",
             f"              z {b[2]:.3f} .. {b[5]:.3f}  ({b[5] - b[2]:.3f})",
             surface_line(meta),
             f"attributes    xyz (float64), {', '.join(meta.attributes) or 'no others'}"
             + ("  (RGB fields all zero: meshes get no colour)"
                if "rgb" in meta.attributes and meta.rgb_max == 0 else ""),
             f"cell grid     {meta.cell_shape[0]} x {meta.cell_shape[1]} cells of "
             f"{meta.cell_size:.4g}, origin ({meta.cell_origin[0]:.3f}, "
             f"{meta.cell_origin[1]:.3f}); {int((counts > 0).sum()):,} cells hold points, "
             f"at most {int(counts.max()):,} in one",
             "crs           " + crs_line(meta.crs),
             f"sources       {len(meta.sources)} file(s)"]
    for s in meta.sources:
        dropped = s.get("dropped_non_finite", 0)
        lines.append(f"  {s['path']}: {s['points']:,} points"
                     + (f", {dropped:,} non-finite dropped" if dropped else ""))
    lines.append("points per cell:")
    width = max(len(label) for label, _ in cell_histogram(counts))
    peak = max(n for _, n in cell_histogram(counts)) or 1
    for label, n in cell_histogram(counts):
        lines.append(f"  {label:>{width}} {n:>9,} {'#' * int(round(40 * n / peak))}")
    return "\n".join(lines)


def print_info(path: str) -> None:
    print(describe(path))


def run(args) -> None:
    print_info(args.store)


def add_parser(sub, common) -> None:
    """The ``info`` subcommand and its flags."""
    info = sub.add_parser("info", parents=[common], help="describe a point store")
    info.add_argument("store", help="point store (HDF5)")

