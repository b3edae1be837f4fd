"""The merged mesh as Wavefront OBJ (``-o area.obj``), the text format every 3-D tool reads.

Vertices less the frame's origin (recorded in a comment, with the CRS), with their colour as
``v x y z r g b`` (0-1; the common extension) where the store has colour, their normals as
``vn``, and triangles ``f a//a b//b c//c`` (1-based). OBJ's records have no fixed size, so the
vertex lines are appended in chunk order (the layout numbers each chunk's vertices after the
previous chunk's) and the faces go to a second temporary file, appended after the vertices
at the end. Text is about three times the size of binary PLY: meant for an area, not a city.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np

from .frame import Frame
from .glb import unit_normals

DIGITS = 6  # decimals of the coordinates: a micrometre in metres, whatever the frame


class ObjWriter:
    """Writes one OBJ: ``part(plan, mesh)`` per chunk, ``strips(faces)``, ``finish()``."""

    def __init__(self, fh, layout, frame: Frame, with_colours: bool, comments=()):
        self.fh, self.frame, self.colours = fh, frame, with_colours
        self.n_vertices, self.written = layout.vertices, 0
        self.faces = tempfile.TemporaryFile(
            dir=os.path.dirname(os.path.abspath(fh.name)) or ".", prefix=".mpirecon-faces-")
        lines = [f"# {c}" for c in comments] + [f"# mpirecon {frame.words()}",
                                                 f"# {layout.vertices} vertices, "
                                                 f"{layout.faces} triangles"]
        fh.write(("\n".join(lines) + "\n").encode("utf-8"))

    def part(self, plan, mesh) -> None:
        if plan.first_vertex != self.written:
            raise AssertionError("OBJ parts must come in the layout's order")
        xyz = self.frame.place(mesh.vertices)
        columns = [xyz]
        fmt = " ".join([f"%.{DIGITS}f"] * 3)
        if self.colours:
            colours = (mesh.colors if mesh.colors is not None
                       else np.full((mesh.n_vertices, 3), 200))
            columns.append(np.asarray(colours, dtype=np.float64) / 255.0)
            fmt += " %.4f %.4f %.4f"
        _lines(self.fh, "v", np.hstack(columns), fmt)
        _lines(self.fh, "vn", unit_normals(mesh), "%.5f %.5f %.5f")
        self.written += mesh.n_vertices
        self.add_faces(mesh.triangles)

    def add_faces(self, triangles) -> None:
        triangles = np.asarray(triangles, dtype=np.int64)
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= self.n_vertices):
            raise ValueError(f"a face refers to a vertex past the mesh's {self.n_vertices}")
        t = triangles + 1
        _lines(self.faces, "f", np.repeat(t, 2, axis=1), "%d//%d %d//%d %d//%d")

    def strips(self, faces) -> None:
        self.add_faces(faces)

    def finish(self) -> None:
        self.faces.seek(0)
        shutil.copyfileobj(self.faces, self.fh, 1 << 22)
        self.faces.close()


def _lines(fh, tag: str, rows: np.ndarray, fmt: str) -> None:
    """``rows`` as text lines ``tag values``, written in blocks."""
    for start in range(0, len(rows), 1 << 18):
        block = rows[start:start + (1 << 18)]
        text = "\n".join(f"{tag} {fmt}" % tuple(r) for r in block)
        fh.write((text + "\n").encode("ascii"))
