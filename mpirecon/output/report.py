"""The run report: per-chunk and per-rank figures, totals, and the configuration used."""

from __future__ import annotations

import json
import os

from .._version import __version__
from ..atomic import write_atomically


def build_report(*, store, output, config: dict, chunks: list[dict], ranks: list[dict],
                 mesh_vertices: int, mesh_triangles: int, seconds: float, n_ranks: int,
                 store_meta, seams=(), resolved=None, quality=None, coverage=None,
                 timeline=()) -> dict:
    chunks = sorted(chunks, key=lambda c: c["id"])
    return {
        "mpirecon_version": __version__,
        "store": os.path.abspath(store),
        "output": os.path.abspath(output) if output else None,  # None: a chunk job
        "ranks_used": n_ranks,
        "configuration": config,
        # what the configuration resolved to for this store and grid
        "resolved": resolved or {},
        "store_summary": {"points": store_meta.point_count, "bbox": list(store_meta.bbox),
                          "crs": store_meta.crs[:200],
                          # the z range of the store's surfaces, and the points isolated
                          # beyond it (store/zrange.py): left out unless --keep-z-outliers
                          "surface_z": (list(store_meta.surface_z) if store_meta.surface_z
                                        else None),
                          "z_outliers": {"below": store_meta.z_outliers[0],
                                         "above": store_meta.z_outliers[1],
                                         "left_out": bool((config.get("filters") or {})
                                                          .get("z_range"))}},
        "chunks": chunks,
        "seams": list(seams),
        # the merged mesh's own figures (merge/quality.merged_quality)
        "quality": quality or {},
        # how much of the input the mesh covers (coverage.py; pipeline._run_coverage)
        "coverage": coverage or {},
        "ranks": sorted(ranks, key=lambda r: r["rank"]),
        # every rank's stages, seconds since the run started (parallel/timeline.py)
        "timeline": sorted(timeline, key=lambda row: (row["rank"], row["start"])),
        "totals": {"points": sum(c["points"] for c in chunks),
                   "points_read": sum(c["points_read"] for c in chunks),
                   "chunks": len(chunks),
                   "chunks_done": sum(c["status"] == "done" for c in chunks),
                   "chunks_empty": sum(c["status"] == "empty" for c in chunks),
                   "chunks_failed": sum(c["status"] == "failed" for c in chunks),
                   "vertices": mesh_vertices, "triangles": mesh_triangles,
                   # the seam strips and corner fills: triangles between chunks
                   "seam_triangles": mesh_triangles - sum(c["triangles"] for c in chunks),
                   "coverage": (coverage or {}).get("fraction"),
                   "seconds": round(seconds, 3)},
    }


def write_report(path: str, report: dict) -> None:
    """Write the JSON report atomically (temporary name, then rename)."""
    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(report, fh, indent=2)
            fh.write("\n")

    write_atomically(path, write)


