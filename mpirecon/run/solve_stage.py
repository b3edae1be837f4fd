"""Stage 1 by the one distributed solve: this rank's chunks read from the store and oriented the
way every solve prepares a chunk (surface.chunk.oriented_cloud), handed to the solver as
points (poissonrecon.solve.distributed_surfaces), and its cuts kept waiting for the density
threshold (run/waiting.py)."""

from __future__ import annotations

import logging
import time

import numpy as np

from ..context import RunContext
from ..errors import ChunkError
from ..geometry.mesh import Mesh
from ..parallel.collective import raise_if_any
from ..poissonrecon.programs import point_records
from ..poissonrecon.solve import cube_of, distributed_surfaces, solver_programs
from ..store.filters import read_chunk
from ..store.reader import StoreReader
from ..surface.chunk import ChunkResult, oriented_cloud

log = logging.getLogger(__name__)


def solved_surfaces(ctx: RunContext, my_chunks, scratch: str, keep):
    """Collective. This rank's chunks after stage 1 by the distributed solve: (results of the
    empty or failed chunks, surfaces waiting as ``keep`` makes them, bytes read). Raises the
    same error on every rank when any part fails."""
    comm = ctx.comm
    programs = solver_programs(comm)
    corner = np.asarray(cube_of(ctx).corner)
    reader = StoreReader(ctx.meta, comm)  # collective open (MPI-IO) when h5py has MPI
    try:
        started = time.perf_counter()
        records, empty, merged, error = {}, [], {}, None
        try:
            with ctx.timeline.stage("read points, normals"):
                records, empty, merged = oriented_records(ctx, reader, my_chunks, corner)
        except Exception as exc:  # noqa: BLE001 - agreed on below
            error = exc
        raise_if_any(comm, error)
        results, surfaces = distributed_surfaces(ctx, programs, reader, records, empty, merged,
                                                 my_chunks, scratch, keep, started)
        return results, surfaces, reader.bytes_read
    finally:
        reader.close()  # collective (skipped when told to stop: the other ranks may be gone)


def oriented_records(ctx: RunContext, reader, my_chunks, corner):
    """This rank's points as solver records relative to the cube's ``corner``, {chunk id:
    records} (each chunk's core points, without their duplicates, with normals estimated over
    its padded box), the chunks too sparse (or degenerate) to mesh, and {chunk id: duplicates
    left out}."""
    config, geometry = ctx.config, ctx.geometry
    records, empty, merged = {}, [], {}
    with_colours = ctx.meta.has_colours
    for chunk in my_chunks:
        cloud = read_chunk(reader, chunk, config.filters, geometry.store_corner)
        try:  # what no solve can mesh fails this chunk, as with the chunk-by-chunk solver
            oriented = oriented_cloud(chunk, cloud, config, geometry.duplicates, ctx.threads,
                                      with_colours)
        except ChunkError as exc:
            if config.on_chunk_error == "fail":
                raise ChunkError(f"chunk {chunk.id} (core box {chunk.core.as_list()}): "
                                 f"{exc}") from None
            log.error("chunk %d failed: %s", chunk.id, exc)
            empty.append(ChunkResult(chunk, Mesh.empty(with_colours), "failed", 0,
                                     len(cloud), 0.0, message=str(exc)))
            continue
        if isinstance(oriented, ChunkResult):
            empty.append(oriented)
            continue
        xyz = oriented.cloud.xyz
        merged[chunk.id] = oriented.merged
        core = chunk.core.contains(xyz[:, 0], xyz[:, 1])
        records[chunk.id] = point_records(xyz[core] - corner, oriented.normals[core])
    return records, empty, merged
