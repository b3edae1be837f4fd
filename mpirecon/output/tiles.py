"""One PLY per chunk (``--tiles DIR``), for viewers that stream tiles.

Each rank writes its own chunks' tiles (each through a temporary name), then rank 0 writes the
index ``tiles.json`` (chunk id, core box, file, vertex and face counts) last: a directory with
tiles but no index is an unfinished run. A tile is the chunk's own clipped mesh with its own
vertex numbering; the seam strips, which belong to two chunks, are only in the merged output.
"""

from __future__ import annotations

import json
import os

from ..atomic import write_atomically
from ..errors import MpireconError, OutputError
from ..geometry.mesh import Mesh, loaded
from ..parallel.collective import first_error
from .ply import write_ply

INDEX_NAME = "tiles.json"


def tile_name(chunk_id: int) -> str:
    return f"tile-{chunk_id:05d}.ply"


def prepare_tile_dir(directory: str) -> None:
    """Rank 0, before any work: create the directory; refuse one that holds another run's
    tiles index (so that stale tiles are never mistaken for this run's)."""
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create the tiles directory: {exc}") from exc
    if not os.access(directory, os.W_OK):
        raise OutputError(f"{directory}: tiles directory is not writable")
    index = os.path.join(directory, INDEX_NAME)
    if os.path.exists(index):
        os.remove(index)  # rewritten at the end of this run, once every tile is written


def write_tiles(comm, directory: str, meshes: dict[int, Mesh], chunks: dict, comments=()):
    """Collective. ``meshes``: this rank's chunk meshes (or MeshOnDisk); ``chunks``: id ->
    Chunk. Returns the index rows on rank 0 (None elsewhere), for write_tile_index once the
    merged mesh is written too."""
    rows, error = [], None
    for cid, mesh in sorted(meshes.items()):
        try:
            mesh = loaded(mesh)  # one at a time when they wait on disk
            write_ply(os.path.join(directory, tile_name(cid)), mesh, comments)
        except (OSError, MpireconError) as exc:
            error = f"{directory}: cannot write tile {cid}: {exc}"
            break
        rows.append({"id": cid, "file": tile_name(cid), "core": chunks[cid].core.as_list(),
                     "vertices": mesh.n_vertices, "triangles": mesh.n_triangles})
    error = first_error(comm, error)
    if error:
        raise OutputError(error)
    all_rows = comm.gather(rows, root=0)
    return None if all_rows is None else sorted((r for part in all_rows for r in part),
                                                key=lambda r: r["id"])


def write_tile_index(directory: str, rows) -> None:
    """Rank 0: ``tiles.json`` from write_tiles' rows, the run's last file, so a run that failed
    after its tiles leaves a directory without an index."""
    index = os.path.join(directory, INDEX_NAME)

    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump({"tiles": rows}, fh, indent=2)

    try:
        write_atomically(index, write)
    except OSError as exc:
        raise OutputError(f"{index}: cannot write the tiles index: {exc}") from None
