"""The merge plan, made on rank 0 from what the chunks send: where every chunk goes in the
merged mesh, the seam strips that zip chunks solved alone, the welds, and the per-seam rows;
and the merged mesh's figures from the chunks' pieces."""

from __future__ import annotations

from dataclasses import dataclass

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


def plan_merge(borders, sizes, config, cell: float, lines) -> MergePlan:
    """Rank 0: zip every interior seam from the gathered polylines, weld the vertices the
    strips join within the weld tolerance, and lay the chunks out in the merged mesh. Chunks
    cut from one shared mesh (a distributed solve) need no strips: the vertices they share are
    made one (merge "zip") or kept apart as the seed's crop keeps them (merge "crop")."""
    sizes_by_chunk = {cid: n for part in sizes for cid, n in part.items()}
    shared = {row[0]: row[4] for part in borders for row in part if row[4] is not None}
    if shared:
        reps = shared_vertex_reps(shared) if config.merge == "zip" else {}
        return MergePlan(plan_layout(sizes_by_chunk, reps, []),
                         shared_seam_rows(reps, config.grid[0], lines), len(reps), {})
    curves = {cid: seams for part in borders for cid, seams, _, _, _ in part}
    folds = [((cid, u), (cid, v)) for part in borders for cid, _, _, f, _ in part
             for u, v in f]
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
    layout = plan_layout(sizes_by_chunk, reps, strips)
    used = {v for tri in strips for v in tri}
    positions = {layout.global_index(*v): p for v, p in positions.items() if v in used}
    return MergePlan(layout, rows, len(reps), positions)


def close_seams(curves, borders, config, cell: float, lines):
    """Rank 0: strip triangles for every interior seam, from the gathered seam polylines
    (``curves[chunk][side]``, taken from ``borders``) and the chunks' corner vertices."""
    nx, ny = config.grid
    corners: dict = {}
    for part in borders:
        for _, _, chunk_corners, _, _ in part:
            for key, vertices in chunk_corners.items():
                corners.setdefault(key, set()).update(vertices)
    tolerance = config.seam_tolerance or 4.0 * cell
    strips, rows = stitch_grid(curves, corners, nx, ny, tolerance, lines)
    for row in rows:
        row["tolerance"] = tolerance
    return strips, rows
