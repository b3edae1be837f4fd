"""The end of a run: how much of its input the mesh covers (agreed on every rank), each rank's
figures, and the report (rank 0 writes it, then the tiles' index, the run's last file, and
says in the log what was made and how good it is)."""

from __future__ import annotations

import logging
import os
import time

import numpy as np

from ..context import RunContext
from ..errors import OutputError
from ..output.outputs import Outputs
from ..output.report import build_report, write_report
from ..output.tiles import write_tile_index
from ..parallel.collective import on_root
from ..parallel.node import peak_rss_bytes
from ..surface.coverage import AREA_WARNING, COVERAGE_CELLS, PROBES, area_sums, weighted_sums
from .write import Written, coverage_words

log = logging.getLogger(__name__)


def run_coverage(comm, summaries, minimum: float) -> dict:
    """Collective: how much of the run's input its mesh covers (surface/coverage.py), on
    every rank (the outputs of a run that covers too little are marked incomplete)."""
    covered, points, ground_covered, ground = comm.allreduce(
        np.array([*weighted_sums(summaries), *area_sums(summaries)]))
    fraction = float(covered / points) if points > 0 else None
    area = float(ground_covered / ground) if ground > 0 else None
    return {"fraction": None if fraction is None else round(fraction, 4),
            "points": int(points), "probes_per_chunk": PROBES, "radius_cells": COVERAGE_CELLS,
            # the share of the ground the input's points stand for (coverage.area_probes)
            "area_fraction": None if area is None else round(area, 4),
            "area": round(float(ground), 3),
            "min_coverage": minimum,
            # the points decide: a survey can honestly be mostly sparse ground (water,
            # fields) that a mesh leaves out; the ground is a warning (_log_coverage)
            "too_low": fraction is not None and fraction < minimum}


def rank_rows(ctx: RunContext, results, bytes_read: int, peak_before_merge: int):
    """Collective: every rank's figures, on rank 0 (None elsewhere)."""
    row = {"rank": ctx.rank, "peak_rss_bytes": peak_rss_bytes(),
           "peak_rss_before_merge_bytes": peak_before_merge,
           "seconds": round(time.perf_counter() - ctx.started, 3), "threads": ctx.threads,
           "chunks": [r.chunk.id for r in results], "bytes_read": int(bytes_read),
           "busy_seconds": round(sum(r.seconds for r in results), 3)}
    return ctx.comm.gather(row, root=0)


def final_report(ctx: RunContext, store: str, outputs: Outputs, summaries, ranks,
                 coverage: dict, written: Written) -> dict:
    """Collective: the report, on every rank; rank 0 writes it (and the tiles' index) and
    logs the run's outcome. A report or index that cannot be written takes the mesh with it:
    a mesh without them would look like a complete run."""
    timeline = gathered_timeline(ctx)
    output, report_path, tiles = outputs.mesh, outputs.report, outputs.tiles

    def finish():
        report = build_report(store=store, output=output, config=ctx.config.as_dict(),
                              chunks=[c for part in summaries for c in part], ranks=ranks,
                              mesh_vertices=written.vertices, mesh_triangles=written.triangles,
                              seconds=time.perf_counter() - ctx.started, n_ranks=ctx.size,
                              store_meta=ctx.meta, seams=written.seam_rows,
                              resolved=ctx.record.as_dict(),
                              quality=written.quality, coverage=coverage, timeline=timeline)
        if report_path:
            try:
                write_report(report_path, report)
            except OSError as exc:
                os.remove(output)
                raise OutputError(f"{report_path}: cannot write the report: {exc}") from exc
        if tiles:  # the index last: without it, the tiles are those of an unfinished run
            try:
                write_tile_index(tiles, written.tile_rows)
            except OutputError:
                os.remove(output)
                raise
        _log_outcome(report, output, coverage, written)
        return report

    return on_root(ctx.comm, finish)


def gathered_timeline(ctx: RunContext) -> list[dict] | None:
    """Collective: every rank's timeline rows, on rank 0 (None elsewhere)."""
    parts = ctx.comm.gather(ctx.timeline.rows(ctx.rank), root=0)
    return None if parts is None else [row for part in parts for row in part]


def _log_outcome(report: dict, output: str, coverage: dict, written: Written) -> None:
    t, quality, seam_rows = report["totals"], written.quality, written.seam_rows
    log.info("wrote %s: %d vertices, %d triangles from %d chunks (%d empty) in %.1f s",
             output, t["vertices"], t["triangles"], t["chunks"], t["chunks_empty"],
             t["seconds"])
    for c in report["chunks"]:
        if c["status"] == "failed":
            log.error("chunk %d (core box %s) could not be meshed: %s", c["id"], c["core"],
                      c["message"])
    _log_coverage(report["chunks"], coverage)
    zipped = all("open_border_edges" in row for row in seam_rows)  # else: one solve, cut
    on_planes = (f", {sum(r['open_border_edges'] + r['open_strip_edges'] for r in seam_rows)}"
                 " of them on the seam planes" if zipped else "")
    log.info("mesh quality: %d open edges (%d within 0.5 of a seam line%s), %d non-manifold "
             "edges, %d connected components, %d seam vertices welded; largest seam gap "
             "before closing %.3g", quality["open_edges"], quality["open_edges_near_seams"],
             on_planes, quality["non_manifold_edges"], quality["components"],
             quality["welded_vertices"],
             max([row["largest_gap"] for row in seam_rows], default=0.0))


def _log_coverage(chunks, coverage: dict) -> None:
    """Rank 0: the run's coverage, loudly when too low (with the chunks that cover least),
    and a warning where it leaves much of the ground out (a sparse region: coverage.py)."""
    if coverage["fraction"] is None:
        return
    area = coverage.get("area_fraction")
    if coverage["too_low"]:
        worst = sorted((c for c in chunks if c.get("coverage") is not None and c["points"]),
                       key=lambda c: c["coverage"])[:3]
        log.error("%s: nearly nothing of the input was meshed. The support trim or the "
                  "density trim may have removed the surface (resolved.support_radius, "
                  "--support-radius, --trim-quantile). Chunks covering least: %s. Give "
                  "--min-coverage 0 if this is expected", coverage_words(coverage),
                  ", ".join(f"{c['id']} ({100 * c['coverage']:.1f}% of {c['points']} points)"
                            for c in worst) or "none measured")
        return
    log.info("the mesh covers %.1f%% of the input points%s (within %g cells of a vertex)",
             100 * coverage["fraction"], "" if area is None
             else f" and {100 * area:.1f}% of the ground they stand for",
             coverage["radius_cells"])
    if area is not None and area < AREA_WARNING:
        worst = sorted((c for c in chunks if c.get("coverage_area") is not None
                        and c["coverage_area"] < AREA_WARNING), key=lambda c: c["coverage_area"])
        log.warning("the mesh leaves %.0f%% of the ground the input stands for uncovered: a "
                    "region much sparser than the rest is not meshed at this cell (a coarser "
                    "--resolution meshes it; see docs/limitations.md). Chunks, with the x-y "
                    "box of their uncovered ground: %s", 100 * (1 - area),
                    "; ".join(f"{c['id']} ({100 * c['coverage_area']:.0f}% covered, "
                              f"{c['uncovered_xy']})" for c in worst[:6]) or "none measured")


def chunk_job_report(ctx: RunContext, got, store: str, report_path, workdir) -> dict:
    """Collective: the report of an independent chunk job (no mesh: the merge makes it)."""
    comm, rank = ctx.comm, ctx.rank
    timeline = gathered_timeline(ctx)
    summaries = comm.gather([g.summary(rank) for g in got], root=0)
    ranks = comm.gather({"rank": rank, "peak_rss_bytes": peak_rss_bytes(),
                         "chunks": [g.chunk.id for g in got],
                         "busy_seconds": round(sum(g.seconds for g in got), 3)}, root=0)

    def finish():
        report = build_report(store=store, output=None, config=ctx.config.as_dict(),
                              chunks=[c for part in summaries for c in part], ranks=ranks,
                              mesh_vertices=0, mesh_triangles=0,
                              seconds=time.perf_counter() - ctx.started, n_ranks=ctx.size,
                              store_meta=ctx.meta, resolved=ctx.record.as_dict(),
                              timeline=timeline)
        report["workdir"] = os.path.abspath(workdir.path)
        if report_path:
            try:
                write_report(report_path, report)
            except OSError as exc:
                raise OutputError(f"{report_path}: cannot write the report: {exc}") from exc
        t = report["totals"]
        log.info("kept %d chunks in %s (%d done, %d empty, %d failed) in %.1f s; merge them "
                 "with 'mpirecon merge %s -o MESH'", t["chunks"], workdir.path, t["chunks_done"],
                 t["chunks_empty"], t["chunks_failed"], t["seconds"], workdir.path)
        return report

    return on_root(comm, finish)
