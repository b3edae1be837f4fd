"""``mpirecon evaluate``: distances from a store's points to a mesh, and its edges."""

from __future__ import annotations

import json

from .args import positive_int


def run(args) -> None:
    evaluate_cli(args.mesh, args.store, args.sample, args.grid)


def evaluate_cli(mesh_path: str, store_path: str, sample: int, grid: str | None = None) -> dict:
    from ..geometry.distance import evaluate
    from ..geometry.grid import Box, parse_grid
    from ..merge.quality import seam_figures, seam_lines
    from ..output.read import read_mesh
    from ..store.format import read_meta
    from ..store.reader import StoreReader

    meta = read_meta(store_path)
    xmin, ymin, _, xmax, ymax, _ = meta.bbox
    with StoreReader(meta) as reader:
        cloud = reader.read_box(Box(xmin, ymin, xmax, ymax, closed_x=True, closed_y=True))
    mesh = read_mesh(mesh_path)
    figures = evaluate(mesh, cloud.xyz, sample)
    if grid:
        seams = seam_lines(meta.bbox_xy, *parse_grid(grid))
        figures["boundary_edges_near_seams"] = seam_figures(mesh, seams)[
            "boundary_edges_near_seams"]
    print(json.dumps(figures, indent=2))
    return figures


def add_parser(sub, common) -> None:
    """The ``evaluate`` subcommand and its flags."""
    ev = sub.add_parser("evaluate", parents=[common],
                        help="distances from a store's points to a mesh, and edges")
    ev.add_argument("mesh", help="mesh (.ply or .h5)")
    ev.add_argument("store", help="point store the mesh was made from")
    ev.add_argument("--sample", type=positive_int, default=200_000,
                    help="points sampled for distances (default 200000)")
    ev.add_argument("--grid", default=None,
                    help="also count open edges within 0.5 of this grid's interior seam lines")
