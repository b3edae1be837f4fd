"""Binary PLY output: one mesh (``write_ply``) and the merged mesh, streamed into one file by
rank 0 one chunk at a time (``write_merged_ply``, through output/streamed.py).

PLY puts all vertices before all faces. The layout (merge/layout.py) gives the offset of every
chunk's vertices and faces, so rank 0 writes both as soon as the chunk arrives, in chunk-id
order: the file is the same whatever rank meshed which chunk. The seam strips come last.
Vertices are double precision: georeferenced coordinates (6.3e6) would lose centimetres in
float32; with --float32 they are single precision less an origin, recorded in a comment
(output/frame.py).
"""

from __future__ import annotations

import numpy as np

from ..atomic import write_atomically
from ..geometry.mesh import Mesh, vertex_normals
from .frame import Frame
from .streamed import write_streamed


def vertex_dtype(with_colors: bool, with_normals: bool = False,
                 float32: bool = False, with_classes: bool = False) -> np.dtype:
    coordinate = "<f4" if float32 else "<f8"
    fields = [("x", coordinate), ("y", coordinate), ("z", coordinate)]
    if with_normals:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if with_colors:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if with_classes:  # the LiDAR class of the vertex's nearest points (surface/classes.py)
        fields += [("classification", "u1")]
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
               with_normals: bool = False, float32: bool = False,
               with_classes: bool = False) -> bytes:
    """Header of a binary little-endian PLY with double-precision vertex coordinates (the
    Montpellier coordinates, 6.3e6, would lose centimetres in float32), or single precision
    for coordinates less an origin (--float32). A comment is one line of at most
    COMMENT_CHARACTERS: line breaks in one become spaces."""
    coordinate = "float" if float32 else "double"
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {_one_line(c)}" for c in comments]
    lines += [f"element vertex {n_vertices}"]
    lines += [f"property {coordinate} {axis}" for axis in "xyz"]
    if with_normals:
        lines += ["property float nx", "property float ny", "property float nz"]
    if with_colors:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    if with_classes:
        lines += ["property uchar classification"]
    lines += [f"element face {n_triangles}",
              f"property list uchar {index_type(n_vertices)[0]} vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


COMMENT_CHARACTERS = 900  # RPly (Open3D's reader) aborts on a header line past 1,024 bytes


def _one_line(comment) -> str:
    text = " ".join(str(comment).split())
    return text if len(text) <= COMMENT_CHARACTERS else text[:COMMENT_CHARACTERS - 4] + " ..."


def vertex_records(mesh: Mesh, with_colors: bool, with_normals: bool = False,
                   frame: Frame | None = None, with_classes: bool = False) -> np.ndarray:
    frame = frame or Frame()
    rec = np.empty(mesh.n_vertices, dtype=vertex_dtype(with_colors, with_normals,
                                                       frame.float32, with_classes))
    rec["x"], rec["y"], rec["z"] = frame.place(mesh.vertices).T
    if with_normals:
        normals = (mesh.normals if mesh.normals is not None
                   else vertex_normals(mesh.vertices, mesh.triangles))
        rec["nx"], rec["ny"], rec["nz"] = np.asarray(normals, dtype=np.float32).T
    if with_colors:
        colors = mesh.colors if mesh.colors is not None else np.full((mesh.n_vertices, 3), 200)
        rec["red"], rec["green"], rec["blue"] = np.asarray(colors, dtype=np.uint8).T
    if with_classes:
        rec["classification"] = mesh.classes if mesh.classes is not None else 1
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
    with_classes = mesh.classes is not None

    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(ply_header(mesh.n_vertices, mesh.n_triangles, with_colors, comments,
                                with_normals, with_classes=with_classes))
            fh.write(vertex_records(mesh, with_colors, with_normals,
                                    with_classes=with_classes).tobytes())
            fh.write(face_records(mesh.triangles, mesh.n_vertices).tobytes())

    write_atomically(path, write)


def write_merged_ply(comm, path: str, parts, layout, with_colours: bool,
                     with_normals: bool = True, comments=(), frame: Frame | None = None,
                     with_classes: bool = False) -> None:
    """Collective. ``parts``: this rank's chunks in final form (merge/layout.finalize_part), a
    mapping read once per chunk (a LazyParts);
    ``layout`` (rank 0 only; None elsewhere): offsets and strip faces. ``frame``: float64 as
    they are (the default), or less an origin, in float32 with --float32 (frame.py). The file
    appears under its name only when complete (temporary name, renamed); on error it does not
    appear at all and every rank raises OutputError."""
    write_streamed(comm, path, parts, layout, (with_colours, with_normals, with_classes),
                   lambda fh, layout, frame: PlyWriter(fh, layout, frame, with_colours,
                                                       with_normals, comments, with_classes),
                   frame)


class PlyWriter:
    """Writes one binary PLY at the layout's offsets: ``part(plan, mesh)`` per chunk,
    ``strips(faces)``, ``finish()`` (output/streamed.py)."""

    def __init__(self, fh, layout, frame: Frame, with_colours: bool, with_normals: bool,
                 comments=(), with_classes: bool = False):
        self.fh, self.frame, self.with_classes = fh, frame, with_classes
        self.fields = (with_colours, with_normals)
        self.n_vertices, self.n_faces = layout.vertices, layout.faces
        if frame.shifted:
            comments = [*comments, f"mpirecon {frame.words()}"]
        self.header = ply_header(layout.vertices, layout.faces, with_colours, comments,
                                 with_normals, frame.float32, with_classes)
        self.vsize = vertex_dtype(with_colours, with_normals, frame.float32,
                                  with_classes).itemsize
        self.fsize = face_dtype(layout.vertices).itemsize
        self.face_base = len(self.header) + layout.vertices * self.vsize
        fh.write(self.header)
        fh.truncate(self.face_base + layout.faces * self.fsize)

    def part(self, plan, mesh) -> None:
        self.fh.seek(len(self.header) + plan.first_vertex * self.vsize)
        self.fh.write(vertex_records(mesh, *self.fields, frame=self.frame,
                                     with_classes=self.with_classes).tobytes())
        self.fh.seek(self.face_base + plan.first_face * self.fsize)
        self.fh.write(face_records(mesh.triangles, self.n_vertices).tobytes())

    def strips(self, faces) -> None:
        if len(faces):
            self.fh.seek(self.face_base + (self.n_faces - len(faces)) * self.fsize)
            self.fh.write(face_records(faces, self.n_vertices).tobytes())

    def finish(self) -> None:
        pass
