"""Streaming chunk meshes to rank 0 one at a time, in chunk-id order, whatever rank holds which:
the writers of the merged mesh (output/) hand each part to a sink as it arrives, so rank 0 never
holds more than the largest chunk (plus, without a work directory, its own chunks' meshes
waiting for their turn)."""

from __future__ import annotations

import numpy as np

from ..errors import MpireconError
from ..geometry.mesh import Mesh
from .collective import recv_array, send_array

TAG_VERTICES, TAG_TRIANGLES, TAG_COLOURS, TAG_NORMALS, TAG_HEADER = 11, 12, 13, 14, 15
TAG_CLASSES = 16


def stream_parts(comm, parts, sink, fields: tuple[bool, bool]) -> str | None:
    """Collective. Every chunk's part reaches rank 0 in chunk-id order and is handed to
    ``sink(chunk, mesh)``, which returns an error message or None; after an error rank 0 keeps
    receiving (so that no sender is left blocked) but stops calling the sink. ``parts``: this
    rank's chunk id -> part, read once each in id order (a LazyParts makes each one when it is
    read: it may fail, and the sender then says so instead of sending it). ``fields``: whether
    colours and normals travel. Returns the first error on every rank."""
    owners = comm.gather(sorted(parts), root=0)
    error = None
    if comm.Get_rank() != 0:
        for cid in sorted(parts):  # the same order rank 0 expects from this rank
            mesh, problem = _take(comm, parts, cid)
            comm.send(problem, dest=0, tag=TAG_HEADER)
            if problem is None:
                _send_mesh(comm, mesh, fields)
            del mesh
    else:
        owner_of = {cid: r for r, cids in enumerate(owners) for cid in cids}
        for cid in sorted(owner_of):
            owner = owner_of[cid]
            if owner == 0:
                mesh, problem = _take(comm, parts, cid)
            else:
                problem = comm.recv(source=owner, tag=TAG_HEADER)
                mesh = None if problem is not None else _recv_mesh(comm, owner, fields)
            if error is None:
                error = problem if problem is not None else sink(cid, mesh)
            del mesh
    return comm.bcast(error, root=0)


def _take(comm, parts, cid: int):
    """(part, None), or (None, why it could not be made)."""
    try:
        return parts[cid], None
    except MemoryError as exc:
        return None, f"rank {comm.Get_rank()}: out of memory making chunk {cid}'s part: {exc}"
    except (MpireconError, OSError) as exc:
        return None, f"rank {comm.Get_rank()}: chunk {cid}: {exc}"


def _send_mesh(comm, mesh: Mesh, fields) -> None:
    send_array(comm, mesh.vertices, 0, TAG_VERTICES)
    send_array(comm, mesh.triangles, 0, TAG_TRIANGLES)
    if fields[0]:
        send_array(comm, mesh.colors, 0, TAG_COLOURS)
    if fields[1]:
        send_array(comm, mesh.normals, 0, TAG_NORMALS)
    if len(fields) > 2 and fields[2]:  # a failed chunk's empty mesh has none
        send_array(comm, mesh.classes if mesh.classes is not None
                   else np.zeros(mesh.n_vertices, np.uint8), 0, TAG_CLASSES)


def _recv_mesh(comm, source: int, fields) -> Mesh:
    vertices = recv_array(comm, source, TAG_VERTICES)
    triangles = recv_array(comm, source, TAG_TRIANGLES)
    colours = recv_array(comm, source, TAG_COLOURS) if fields[0] else None
    normals = recv_array(comm, source, TAG_NORMALS) if fields[1] else None
    classes = recv_array(comm, source, TAG_CLASSES) if len(fields) > 2 and fields[2] else None
    return Mesh(vertices, triangles, colours, normals, classes)
