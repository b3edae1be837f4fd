"""Writing the merged mesh: rank 0 streams the chunk meshes into one binary PLY, one chunk at a
time, so it never holds more than the largest chunk mesh (plus its own chunks).

PLY puts all vertices before all faces. Every chunk's vertex and face counts are gathered first,
so rank 0 knows the byte offset of each chunk's vertices and faces and writes both as soon as
the chunk arrives, in chunk-id order: the file is the same whatever rank meshed which chunk.
"""

from __future__ import annotations

import os

import numpy as np

from .collective import recv_array, send_array
from .errors import InputError
from .mesh import FACE_DTYPE, Mesh, face_records, ply_header, vertex_dtype, vertex_records

TAG_VERTICES, TAG_TRIANGLES, TAG_COLOURS = 11, 12, 13


def write_merged_ply(comm, path: str, local: dict[int, Mesh], with_colours: bool,
                     comments=(), extra_faces=None) -> tuple[int, int]:
    """Collective. ``local`` maps chunk id -> mesh for the chunks this rank owns;
    ``extra_faces`` (rank 0 only) are triangles between chunks, as (chunk, local vertex)
    triples (the seam strips), written after the chunks' own faces.
    Returns (vertices, triangles) of the merged mesh on every rank. The file appears under its
    name only when complete (temporary name, renamed); on error it does not appear at all."""
    counts = comm.gather({cid: (m.n_vertices, m.n_triangles) for cid, m in local.items()}, root=0)
    plan = None
    if comm.Get_rank() == 0:
        owner_of = {cid: r for r, part in enumerate(counts) for cid in part}
        sizes = {cid: part[cid] for part in counts for cid in part}
        plan = (sorted(owner_of), owner_of, sizes)
    order, owner_of, sizes = comm.bcast(plan, root=0)

    rank = comm.Get_rank()
    if rank != 0:
        for cid in order:
            if owner_of[cid] == rank:
                _send_mesh(comm, local[cid], with_colours)
        error = None
    else:
        error = _receive_and_write(comm, path, order, owner_of, sizes, local, with_colours,
                                   comments, extra_faces or [])
    error, n_extra = comm.bcast((error, len(extra_faces or [])), root=0)
    if error is not None:
        raise InputError(error)
    total_v = sum(sizes[c][0] for c in order)
    total_f = sum(sizes[c][1] for c in order) + n_extra
    return total_v, total_f


def _send_mesh(comm, mesh: Mesh, with_colours: bool) -> None:
    send_array(comm, mesh.vertices, 0, TAG_VERTICES)
    send_array(comm, mesh.triangles, 0, TAG_TRIANGLES)
    if with_colours:
        send_array(comm, mesh.colors, 0, TAG_COLOURS)


def _recv_mesh(comm, source: int, with_colours: bool) -> Mesh:
    vertices = recv_array(comm, source, TAG_VERTICES)
    triangles = recv_array(comm, source, TAG_TRIANGLES)
    colours = recv_array(comm, source, TAG_COLOURS) if with_colours else None
    return Mesh(vertices, triangles, colours)


def _receive_and_write(comm, path, order, owner_of, sizes, local, with_colours, comments,
                       extra_faces):
    """Rank 0. Keeps receiving after a write error so that no sender is left blocked."""
    total_v = sum(sizes[c][0] for c in order)
    total_f = sum(sizes[c][1] for c in order) + len(extra_faces)
    first_vertex, start = {}, 0
    for cid in order:
        first_vertex[cid] = start
        start += sizes[cid][0]
    header = ply_header(total_v, total_f, with_colours, comments)
    vsize = vertex_dtype(with_colours).itemsize
    face_base = len(header) + total_v * vsize
    tmp = f"{path}.tmp-{os.getpid()}"
    error, fh = None, None
    try:
        fh = open(tmp, "wb")
        fh.write(header)
        fh.truncate(face_base + total_f * FACE_DTYPE.itemsize)
    except OSError as exc:
        error = f"{path}: cannot write the mesh: {exc}"
    v_start = f_start = 0
    for cid in order:
        owner = owner_of[cid]
        mesh = local[cid] if owner == 0 else _recv_mesh(comm, owner, with_colours)
        if error is None:
            try:
                fh.seek(len(header) + v_start * vsize)
                fh.write(vertex_records(mesh, with_colours).tobytes())
                fh.seek(face_base + f_start * FACE_DTYPE.itemsize)
                fh.write(face_records(mesh.triangles, shift=v_start).tobytes())
            except (OSError, ValueError) as exc:
                error = f"{path}: cannot write the mesh: {exc}"
        v_start += sizes[cid][0]
        f_start += sizes[cid][1]
        del mesh
    if error is None and extra_faces:
        try:
            extra = np.array([[first_vertex[c] + i for c, i in tri] for tri in extra_faces],
                             dtype=np.int64)
            fh.seek(face_base + f_start * FACE_DTYPE.itemsize)
            fh.write(face_records(extra).tobytes())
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
