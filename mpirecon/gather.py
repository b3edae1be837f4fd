"""Writing the merged mesh as one binary PLY: rank 0 streams the chunks' final parts into it,
one chunk at a time, so it never holds more than the largest chunk (plus, without a work
directory, its own chunks' meshes waiting for their turn).

PLY puts all vertices before all faces. The layout (assemble.py) gives the offset of every
chunk's vertices and faces, so rank 0 writes both as soon as the chunk arrives, in chunk-id
order: the file is the same whatever rank meshed which chunk. The seam strips come last.
"""

from __future__ import annotations

import os

from .collective import recv_array, send_array
from .errors import InputError, MpireconError
from .mesh import FACE_DTYPE, Mesh, face_records, ply_header, vertex_dtype, vertex_records

TAG_VERTICES, TAG_TRIANGLES, TAG_COLOURS, TAG_NORMALS, TAG_HEADER = 11, 12, 13, 14, 15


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


def _recv_mesh(comm, source: int, fields) -> Mesh:
    vertices = recv_array(comm, source, TAG_VERTICES)
    triangles = recv_array(comm, source, TAG_TRIANGLES)
    colours = recv_array(comm, source, TAG_COLOURS) if fields[0] else None
    normals = recv_array(comm, source, TAG_NORMALS) if fields[1] else None
    return Mesh(vertices, triangles, colours, normals)


def write_merged_ply(comm, path: str, parts, layout, with_colours: bool,
                     with_normals: bool = True, comments=()) -> None:
    """Collective. ``parts``: this rank's chunks in final form (assemble.finalize_part), a
    mapping read once per chunk (a LazyParts);
    ``layout`` (rank 0 only; None elsewhere): offsets and strip faces. The file appears under
    its name only when complete (temporary name, renamed); on error it does not appear at all
    and every rank raises InputError."""
    fields = (with_colours, with_normals)
    state = {"fh": None, "error": None}
    if comm.Get_rank() == 0:
        header = ply_header(layout.vertices, layout.faces, with_colours, comments, with_normals)
        vsize = vertex_dtype(with_colours, with_normals).itemsize
        face_base = len(header) + layout.vertices * vsize
        tmp = f"{path}.tmp-{os.getpid()}"
        try:
            state["fh"] = open(tmp, "wb")
            state["fh"].write(header)
            state["fh"].truncate(face_base + layout.faces * FACE_DTYPE.itemsize)
        except OSError as exc:
            state["error"] = f"{path}: cannot write the mesh: {exc}"

    def sink(cid, mesh):
        if state["error"] is not None:
            return state["error"]
        plan, fh = layout.parts[cid], state["fh"]
        try:
            fh.seek(len(header) + plan.first_vertex * vsize)
            fh.write(vertex_records(mesh, with_colours, with_normals).tobytes())
            fh.seek(face_base + plan.first_face * FACE_DTYPE.itemsize)
            fh.write(face_records(mesh.triangles).tobytes())
        except (OSError, ValueError) as exc:
            return f"{path}: cannot write the mesh: {exc}"
        return None

    error = stream_parts(comm, parts, sink, fields)
    if comm.Get_rank() == 0:
        error = _finish_ply(path, tmp, state["fh"], error, layout, face_base)
    error = comm.bcast(error, root=0)
    if error is not None:
        raise InputError(error)


def _finish_ply(path, tmp, fh, error, layout, face_base):
    """Rank 0: the strips, then close and rename (or remove the temporary file)."""
    if error is None and len(layout.strip_faces):
        try:
            fh.seek(face_base + (layout.faces - len(layout.strip_faces)) * FACE_DTYPE.itemsize)
            fh.write(face_records(layout.strip_faces).tobytes())
        except (OSError, ValueError) as exc:
            error = f"{path}: cannot write the mesh: {exc}"
    if fh is not None:
        try:
            fh.close()
        except OSError as exc:
            error = error or f"{path}: cannot write the mesh: {exc}"
    if error is None:
        try:
            os.replace(tmp, path)
        except OSError as exc:
            error = f"{path}: cannot write the mesh: {exc}"
    if os.path.exists(tmp):
        os.remove(tmp)
    return error


def check_writable(path: str) -> None:
    """Fail early, before any work, when the output cannot be created."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(directory):
        raise InputError(f"{path}: output directory {directory} does not exist")
    if not os.access(directory, os.W_OK):
        raise InputError(f"{path}: output directory {directory} is not writable")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a directory")

