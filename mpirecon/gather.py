"""Writing the merged mesh as one binary PLY: rank 0 streams the chunks' final parts into it,
one chunk at a time, so it never holds more than the largest chunk (plus its own chunks).

PLY puts all vertices before all faces. The layout (assemble.py) gives the offset of every
chunk's vertices and faces, so rank 0 writes both as soon as the chunk arrives, in chunk-id
order: the file is the same whatever rank meshed which chunk. The seam strips come last.
"""

from __future__ import annotations

import os

from .collective import recv_array, send_array
from .errors import InputError
from .mesh import FACE_DTYPE, Mesh, face_records, ply_header, vertex_dtype, vertex_records

TAG_VERTICES, TAG_TRIANGLES, TAG_COLOURS, TAG_NORMALS = 11, 12, 13, 14


def stream_parts(comm, parts: dict[int, Mesh], sink, fields: tuple[bool, bool]) -> str | None:
    """Collective. Every chunk's part reaches rank 0 in chunk-id order and is handed to
    ``sink(chunk, mesh)``, which returns an error message or None; after an error rank 0 keeps
    receiving (so that no sender is left blocked) but stops calling the sink. ``fields``: whether
    colours and normals travel. Returns the first error on every rank."""
    owners = comm.gather(sorted(parts), root=0)
    error = None
    if comm.Get_rank() != 0:
        for cid in sorted(parts):  # the same order rank 0 expects from this rank
            _send_mesh(comm, parts[cid], fields)
    else:
        owner_of = {cid: r for r, cids in enumerate(owners) for cid in cids}
        for cid in sorted(owner_of):
            owner = owner_of[cid]
            mesh = parts[cid] if owner == 0 else _recv_mesh(comm, owner, fields)
            if error is None:
                error = sink(cid, mesh)
            del mesh
    return comm.bcast(error, root=0)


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


def write_merged_ply(comm, path: str, parts: dict[int, Mesh], layout, with_colours: bool,
                     with_normals: bool = True, comments=()) -> None:
    """Collective. ``parts``: this rank's chunks in final form (assemble.finalize_part);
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

