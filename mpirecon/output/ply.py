"""Binary PLY output: one mesh (``write_ply``) and the merged mesh, streamed into one file by
rank 0 one chunk at a time (``write_merged_ply``).

PLY puts all vertices before all faces. The layout (merge/layout.py) gives the offset of every
chunk's vertices and faces, so rank 0 writes both as soon as the chunk arrives, in chunk-id
order: the file is the same whatever rank meshed which chunk. The seam strips come last.
Vertices are double precision: georeferenced coordinates (6.3e6) would lose centimetres in
float32.
"""

from __future__ import annotations

import os

import numpy as np

from ..atomic import temporary_name, write_atomically
from ..errors import OutputError
from ..geometry.mesh import Mesh, vertex_normals
from ..parallel.streaming import stream_parts


def vertex_dtype(with_colors: bool, with_normals: bool = False) -> np.dtype:
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if with_normals:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if with_colors:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    return np.dtype(fields)


# the face indices: int (what every reader takes) up to 2^31 vertices, uint up to 2^32, int64
# beyond (an extension of the format; the solver's own files say "longlong")
_INDEX_TYPES = ((2 ** 31, "int", "<i4"), (2 ** 32, "uint", "<u4"), (None, "int64", "<i8"))


def index_type(n_vertices: int) -> tuple[str, str]:
    """(PLY type name, numpy dtype) of the face indices of a mesh of ``n_vertices``."""
    for limit, name, dtype in _INDEX_TYPES:
        if limit is None or n_vertices <= limit:
            return name, dtype
    raise AssertionError("unreachable")


def face_dtype(n_vertices: int) -> np.dtype:
    return np.dtype([("n", "u1"), ("v", index_type(n_vertices)[1], (3,))])




def ply_header(n_vertices: int, n_triangles: int, with_colors: bool, comments=(),
               with_normals: bool = False) -> bytes:
    """Header of a binary little-endian PLY with double-precision vertex coordinates: the
    Montpellier coordinates (6.3e6) would lose centimetres in float32."""
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines += [f"element vertex {n_vertices}",
              "property double x", "property double y", "property double z"]
    if with_normals:
        lines += ["property float nx", "property float ny", "property float nz"]
    if with_colors:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    lines += [f"element face {n_triangles}",
              f"property list uchar {index_type(n_vertices)[0]} vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


def vertex_records(mesh: Mesh, with_colors: bool, with_normals: bool = False) -> np.ndarray:
    rec = np.empty(mesh.n_vertices, dtype=vertex_dtype(with_colors, with_normals))
    rec["x"], rec["y"], rec["z"] = mesh.vertices.T
    if with_normals:
        normals = (mesh.normals if mesh.normals is not None
                   else vertex_normals(mesh.vertices, mesh.triangles))
        rec["nx"], rec["ny"], rec["nz"] = np.asarray(normals, dtype=np.float32).T
    if with_colors:
        colors = mesh.colors if mesh.colors is not None else np.full((mesh.n_vertices, 3), 200)
        rec["red"], rec["green"], rec["blue"] = np.asarray(colors, dtype=np.uint8).T
    return rec


def face_records(triangles: np.ndarray, n_vertices: int, shift: int = 0) -> np.ndarray:
    """The faces as records of a mesh of ``n_vertices`` (which sets the index type)."""
    rec = np.empty(len(triangles), dtype=face_dtype(n_vertices))
    rec["n"] = 3
    if len(triangles) and (triangles.max() + shift >= n_vertices or triangles.min() < 0):
        raise ValueError(f"a face refers to a vertex past the mesh's {n_vertices}")
    rec["v"] = triangles + shift
    return rec


def write_ply(path: str, mesh: Mesh, comments=()) -> None:
    """Write one mesh as binary PLY, through a temporary name renamed when complete."""
    with_colors = mesh.colors is not None
    with_normals = mesh.normals is not None

    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(ply_header(mesh.n_vertices, mesh.n_triangles, with_colors, comments,
                                with_normals))
            fh.write(vertex_records(mesh, with_colors, with_normals).tobytes())
            fh.write(face_records(mesh.triangles, mesh.n_vertices).tobytes())

    write_atomically(path, write)


def write_merged_ply(comm, path: str, parts, layout, with_colours: bool,
                     with_normals: bool = True, comments=()) -> None:
    """Collective. ``parts``: this rank's chunks in final form (merge/layout.finalize_part), a
    mapping read once per chunk (a LazyParts);
    ``layout`` (rank 0 only; None elsewhere): offsets and strip faces. The file appears under
    its name only when complete (temporary name, renamed); on error it does not appear at all
    and every rank raises OutputError."""
    fields = (with_colours, with_normals)
    state = {"fh": None, "error": None}
    if comm.Get_rank() == 0:
        header = ply_header(layout.vertices, layout.faces, with_colours, comments, with_normals)
        vsize = vertex_dtype(with_colours, with_normals).itemsize
        fsize = face_dtype(layout.vertices).itemsize
        face_base = len(header) + layout.vertices * vsize
        tmp = temporary_name(path)
        try:
            state["fh"] = open(tmp, "wb")
            state["fh"].write(header)
            state["fh"].truncate(face_base + layout.faces * fsize)
        except OSError as exc:
            state["error"] = f"{path}: cannot write the mesh: {exc}"

    def sink(cid, mesh):
        if state["error"] is not None:
            return state["error"]
        plan, fh = layout.parts[cid], state["fh"]
        try:
            fh.seek(len(header) + plan.first_vertex * vsize)
            fh.write(vertex_records(mesh, with_colours, with_normals).tobytes())
            fh.seek(face_base + plan.first_face * fsize)
            fh.write(face_records(mesh.triangles, layout.vertices).tobytes())
        except (OSError, ValueError) as exc:
            return f"{path}: cannot write the mesh: {exc}"
        return None

    error = stream_parts(comm, parts, sink, fields)
    if comm.Get_rank() == 0:
        error = _finish_ply(path, tmp, state["fh"], error, layout, face_base)
    error = comm.bcast(error, root=0)
    if error is not None:
        raise OutputError(error)


def _finish_ply(path, tmp, fh, error, layout, face_base):
    """Rank 0: the strips, then close and rename (or remove the temporary file)."""
    if error is None and len(layout.strip_faces):
        try:
            fsize = face_dtype(layout.vertices).itemsize
            fh.seek(face_base + (layout.faces - len(layout.strip_faces)) * fsize)
            fh.write(face_records(layout.strip_faces, layout.vertices).tobytes())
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
