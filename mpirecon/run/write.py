"""The merged mesh written from every rank's finished chunks: rank 0 plans the merge from the
chunks' borders (merge/plan.py), each rank turns its chunks into their final parts one at a
time as the writer takes them (with a work directory the finished meshes wait on disk until
then: held.py), the writer of the output's format (PLY, HDF5, glTF, OBJ) and the tiles take
them, and the merged mesh's figures are put together from each part's share. Collective:
every rank reaches every step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..context import RunContext
from ..errors import OutputError
from ..geometry.borders import seam_vertex_mask
from ..geometry.grid import interior_seams
from ..geometry.mesh import loaded
from ..merge.layout import finalize_part, global_indices
from ..merge.plan import plan_merge
from ..merge.quality import part_quality
from ..output.formats import output_format
from ..output.frame import frame_for
from ..output.glb import GlbWriter
from ..output.mesh_h5 import write_merged_h5
from ..output.obj import ObjWriter
from ..output.outputs import Outputs
from ..output.ply import write_merged_ply
from ..output.sidecars import prj_path, write_prj
from ..output.streamed import write_streamed
from ..output.tiles import write_tiles
from ..output.tiles3d import write_3dtiles, write_tileset
from ..output.xdmf import write_xdmf, xdmf_path
from ..parallel.collective import on_root
from ..store.crs import store_epsg
from .held import LazyParts, let_go


@dataclass
class Written:
    """What the writing left for the report, on rank 0 (None and zeros elsewhere)."""

    vertices: int = 0
    triangles: int = 0
    seam_rows: list | None = None
    quality: dict | None = None
    tile_rows: list | None = None   # the tiles' index, written last by the report's stage


def write_outputs(ctx: RunContext, results, outputs: Outputs, coverage: dict,
                  workdir=None) -> Written:
    """Collective: the merged mesh (and the per-chunk tiles, the 3D Tiles tileset after the
    mesh), marked incomplete where chunks failed or the mesh covers too little of its input.
    Every rank's finished meshes are let go, written or not."""
    comm, rank = ctx.comm, ctx.rank
    tiles, tiles3d = outputs.tiles, outputs.tiles3d
    try:
        with ctx.timeline.stage("merge plan (seams, weld)"):
            merge, my_plans = _merge_plan(ctx, results)
        comments = _header_comments(ctx, results, coverage)
        tile_rows = None
        if tiles:
            tile_rows = write_tiles(comm, tiles, {r.chunk.id: r.mesh for r in results},
                                    {r.chunk.id: r.chunk for r in results}, comments["ply"])
        tileset = None
        if tiles3d:  # from the chunks' meshes, before the merged mesh's write lets them go
            with ctx.timeline.stage("3D tiles"):
                b = ctx.meta.bbox
                tileset = write_3dtiles(
                    comm, tiles3d, {r.chunk.id: r.mesh for r in results}, ctx.config.grid,
                    ctx.meta.crs,
                    ((b[0] + b[3]) / 2, (b[1] + b[4]) / 2, (b[2] + b[5]) / 2),
                    ctx.meta.has_colours, outputs.vertical_datum or ctx.meta.vertical_datum)
                if tileset is not None:  # rank 0's: how the heights were moved
                    ctx.record.heights = tileset["extras"]["heights"]
        parts, pieces = _final_parts(results, my_plans, ctx)
        layout = merge.layout if rank == 0 else None
        with ctx.timeline.stage("write mesh"):
            _write_mesh(ctx, outputs.mesh, parts, layout, comments, outputs.frame_options)
        if tiles3d:  # the tileset last: a directory without it is an unfinished run's
            on_root(comm, lambda: write_tileset(tiles3d, tileset))
    finally:  # what a failed write did not take
        for r in results:
            let_go(r.mesh)
        if workdir is not None:
            workdir.remove_merge_dir()
    with ctx.timeline.stage("mesh quality"):
        quality = _merged_quality(comm, pieces, merge, ctx.geometry.lines)
    if rank != 0:
        return Written()
    return Written(merge.layout.vertices, merge.layout.faces, merge.rows, quality, tile_rows)


def _write_mesh(ctx: RunContext, output: str, parts, layout, comments: dict,
                frame_options) -> None:
    """Collective: the merged mesh in the format its name asks for."""
    comm, colours, classes = ctx.comm, ctx.meta.has_colours, ctx.meta.has_classes
    fmt = output_format(output)
    frame = frame_for(fmt, *frame_options, ctx.meta.bbox)
    if fmt == "h5":  # with the XDMF sidecar that ParaView and meshio open it by
        write_merged_h5(comm, output, parts, layout, colours, comments["h5"], classes)
        on_root(comm, lambda: _sidecar(output, xdmf_path(output), "XDMF", lambda: write_xdmf(
            output, layout.vertices, layout.faces, colours, classes)))
        return
    if fmt == "ply":
        write_merged_ply(comm, output, parts, layout, colours, comments=comments["ply"],
                         frame=frame, with_classes=classes)
    elif fmt == "obj":
        write_streamed(comm, output, parts, layout, (colours, True),
                       lambda fh, layout, frame: ObjWriter(fh, layout, frame, colours,
                                                           comments["ply"]), frame)
    else:
        extras = {"crs": ctx.meta.crs, "epsg": store_epsg(ctx.meta),
                  "mpirecon": comments["ply"]} if comm.Get_rank() == 0 else {}
        write_streamed(comm, output, parts, layout, (colours, True, classes),
                       lambda fh, layout, frame: GlbWriter(fh, layout, frame, colours, extras,
                                                           classes), frame)
    if ctx.meta.crs:  # the CRS in full, as GIS tools read it beside a file
        on_root(comm, lambda: _sidecar(output, prj_path(output), "CRS (.prj)",
                                       lambda: write_prj(output, ctx.meta.crs)))


def _sidecar(output: str, path: str, what: str, write) -> None:
    try:
        write()
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the {what} sidecar of {output}: {exc}") from None


def _merge_plan(ctx: RunContext, results):
    """Collective: rank 0's merge plan from every chunk's borders and sizes (None elsewhere),
    and this rank's chunks' places in the merged mesh."""
    comm, rank, config, geometry = ctx.comm, ctx.rank, ctx.config, ctx.geometry
    borders = comm.gather([r.borders() for r in results], root=0)
    sizes = comm.gather({r.chunk.id: (r.mesh.n_vertices, r.mesh.n_triangles)
                         for r in results}, root=0)

    def plan(borders=borders):
        return plan_merge([b for part in borders for b in part],
                          {cid: n for part in sizes for cid, n in part.items()}, config,
                          geometry.cell, geometry.lines)

    merge = on_root(comm, plan, broadcast=False)
    del borders
    my_plans = comm.scatter([{cid: merge.layout.parts[cid] for cid in part}
                             for part in sizes] if rank == 0 else None, root=0)
    return merge, my_plans


def _header_comments(ctx: RunContext, results, coverage: dict) -> dict:
    """Collective: what the outputs say of the run in their headers (PLY comments, HDF5
    attributes), "INCOMPLETE" first where chunks failed or the mesh covers too little."""
    config, meta = ctx.config, ctx.meta
    failed = sorted(c for part in ctx.comm.allgather([r.chunk.id for r in results
                                                      if r.status == "failed"]) for c in part)
    ply = [f"mpirecon {config.method} grid {config.grid[0]}x{config.grid[1]} "
           f"merge {config.merge}"]
    if meta.crs:  # in full in the .prj sidecar: readers built on RPly (Open3D) crash on
        epsg = store_epsg(meta)  # a header line past 1 kB
        ply += ([f"crs EPSG:{epsg}"] if epsg else []) + [
            f"crs_wkt_head {' '.join(meta.crs.split())[:60]}"]
    if failed:  # the mesh is written, but must not look complete
        ply.insert(0, f"mpirecon INCOMPLETE: chunks {' '.join(map(str, failed))} failed (see "
                      "the report)")
    if coverage["too_low"]:
        ply.insert(0, f"mpirecon INCOMPLETE: {coverage_words(coverage)}")
    h5 = {"crs": meta.crs, "grid": f"{config.grid[0]}x{config.grid[1]}",
          "merge": config.merge, "method": config.method,
          "failed_chunks": np.array(failed, dtype=np.int64),
          "coverage": np.nan if coverage["fraction"] is None else coverage["fraction"],
          "coverage_too_low": coverage["too_low"]}
    return {"ply": ply, "h5": h5}


def coverage_words(coverage: dict) -> str:
    """What the mesh covers, points and ground (surface/coverage.py), against the minimum."""
    area = coverage.get("area_fraction")
    ground = "" if area is None else f" and {100 * area:.1f}% of the ground they stand for"
    return (f"the mesh covers only {100 * coverage['fraction']:.1f}% of the input points{ground} "
            f"(less than --min-coverage {coverage['min_coverage']:g})")


def _final_parts(results, my_plans, ctx: RunContext) -> tuple[LazyParts, list[dict]]:
    """This rank's chunks as final parts (welded vertices removed, global vertex numbers),
    made one at a time as the writer takes them, and the list that receives each one's share
    of the merged mesh's figures as it is made."""
    seams = interior_seams(ctx.geometry.lines)
    pieces: list[dict] = []

    def make(r):
        mesh, plan = loaded(r.mesh), my_plans[r.chunk.id]
        if r.shared is None:
            on_seam = seam_vertex_mask(mesh, r.chunk, *ctx.config.grid)
        else:  # cut from one shared mesh: the vertices other chunks may hold too
            on_seam = np.zeros(mesh.n_vertices, dtype=bool)
            on_seam[r.shared[0]] = True
        index = global_indices(mesh.n_vertices, plan)
        pieces.append(part_quality(mesh, on_seam, index, r.chunk.id, seams))
        return finalize_part(mesh, plan)

    return LazyParts(results, make), pieces


def _merged_quality(comm, pieces, merge, lines):
    """Collective: the merged mesh's figures on rank 0 (None elsewhere)."""
    pieces = comm.gather(pieces, root=0)
    return on_root(comm, lambda p=pieces: merge.quality(p, interior_seams(lines)),
                   broadcast=False)
