"""The merge plan, made on rank 0 from what the chunks send: where every chunk goes in the
merged mesh, the seam strips that zip chunks solved alone, the welds, and the per-seam rows;
and the merged mesh's figures from the chunks' pieces."""

from __future__ import annotations

from dataclasses import dataclass

from ..geometry.borders import ChunkBorders
from .layout import Layout, plan_layout
from .quality import merged_quality
from .stitch import stitch_grid
from .weld import (
    WELD_FRACTION,
    apply_welds,
    border_edge_uses,
    left_open,
    plan_welds,
    seam_positions,
    shared_seam_rows,
    shared_vertex_reps,
    weld_candidates,
)


@dataclass
class MergePlan:
    """Rank 0: where every chunk goes in the merged mesh, the seam strips and welds."""

    layout: Layout
    rows: list[dict]                   # per seam figures
    welded: int                        # vertices welded onto a neighbour's
    positions: dict                    # global index -> xyz of the strips' vertices

    def quality(self, pieces, seams) -> dict:
        figures = merged_quality([p for part in pieces for p in part],
                                 self.layout.strip_faces, self.positions, seams)
        return {"vertices": self.layout.vertices, "triangles": self.layout.faces,
                **figures, "welded_vertices": self.welded,
                "strip_triangles": int(len(self.layout.strip_faces))}


def plan_merge(borders: list[ChunkBorders], sizes: dict, config, cell: float,
               lines) -> MergePlan:
    """Rank 0: zip every interior seam from the chunks' ``borders``, weld the vertices the
    strips join within the weld tolerance, and lay the chunks out in the merged mesh
    (``sizes``: chunk id -> (vertices, triangles)). Chunks cut from one shared mesh (a
    distributed solve) need no strips: the vertices they share are made one (merge "zip") or
    kept apart as the seed's crop keeps them (merge "crop")."""
    shared = {b.chunk: b.shared for b in borders if b.shared is not None}
    if shared:
        reps = shared_vertex_reps(shared) if config.merge == "zip" else {}
        return MergePlan(plan_layout(sizes, reps, []),
                         shared_seam_rows(reps, config.grid[0], lines), len(reps), {})
    curves = {b.chunk: b.seams for b in borders}
    folds = [((b.chunk, u), (b.chunk, v)) for b in borders for u, v in b.folds]
    positions = seam_positions(curves)
    strips, rows, reps = [], [], {}
    if config.merge == "zip":
        strips, rows = close_seams(curves, borders, config, cell, lines)
        tolerance = (config.weld_tolerance if config.weld_tolerance is not None
                     else WELD_FRACTION * cell)
        if tolerance > 0:
            reps = plan_welds(weld_candidates(strips, positions, tolerance))
        # welded or not: no strip may give an edge a third triangle
        border_uses = border_edge_uses(curves, reps, folds)
        strips = apply_welds(strips, reps, border_uses)
        left_open(rows, curves, reps, strips, border_uses)
        for row in rows:
            row["weld_tolerance"] = tolerance
    layout = plan_layout(sizes, reps, strips)
    used = {v for tri in strips for v in tri}
    positions = {layout.global_index(*v): p for v, p in positions.items() if v in used}
    return MergePlan(layout, rows, len(reps), positions)


def close_seams(curves, borders, config, cell: float, lines):
    """Rank 0: strip triangles for every interior seam, from the gathered seam polylines
    (``curves[chunk][side]``, taken from ``borders``) and the chunks' corner vertices."""
    nx, ny = config.grid
    corners: dict = {}
    for b in borders:
        for key, vertices in b.corners.items():
            corners.setdefault(key, set()).update(vertices)
    tolerance = config.seam_tolerance or 4.0 * cell
    strips, rows = stitch_grid(curves, corners, nx, ny, tolerance, lines)
    for row in rows:
        row["tolerance"] = tolerance
    return strips, rows
