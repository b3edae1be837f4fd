"""The merged mesh as binary glTF 2.0 (``-o city.glb``), for viewers and game engines.

One mesh, one primitive of triangles: POSITION (float32, less the frame's origin), NORMAL
(float32, unit), COLOR_0 (normalised unsigned bytes, RGBA) where the store has colour,
_FEATURE_ID_0 (each vertex's LiDAR class: EXT_mesh_features, with the classes' property table in
EXT_structural_metadata, features.py) where the store has classes, and uint32 indices. glTF is
y-up and the store z-up: the one node turns the mesh with a rotation of -90 degrees about x, and
records the origin and the CRS in its ``extras`` (a glTF file has no place for either). The
binary chunk has a fixed layout known from the merge layout, so rank 0 writes each part at its
offsets as it arrives; the JSON chunk, which must give the exact bounds of the positions, is
written last into room kept for it at the front of the file.

A GLB's lengths are 32-bit: a mesh whose file would pass 4 GiB is refused before anything is
written (PLY and HDF5 have no such limit; 3D Tiles split a city into tiles).
"""

from __future__ import annotations

import json
import struct

import numpy as np

from .._version import __version__
from ..errors import OutputError
from ..geometry.mesh import vertex_normals
from .features import (
    ALIGN,
    FEATURE_STRIDE,
    feature_id_bytes,
    features_extension,
    metadata_extension,
    property_table_views,
)
from .frame import Frame

MAGIC, VERSION, JSON_CHUNK, BIN_CHUNK = 0x46546C67, 2, 0x4E4F534A, 0x004E4942
FLOAT, UNSIGNED_BYTE, UNSIGNED_INT = 5126, 5121, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, TRIANGLES = 34962, 34963, 4
Z_UP_TO_Y_UP = [-0.7071067811865476, 0.0, 0.0, 0.7071067811865476]  # x, y, z, w
LARGEST = 2 ** 32 - 1
JSON_ROOM = 4096  # bytes kept for the JSON chunk beyond what it takes with the widest bounds


def _pad(n: int) -> int:
    return (n + 3) // 4 * 4


class GlbWriter:
    """Writes one GLB: ``part(plan, mesh)`` per chunk, ``strips(faces)``, ``finish()``."""

    def __init__(self, fh, layout, frame: Frame, with_colours: bool, extras: dict,
                 with_classes: bool = False):
        self.fh, self.frame, self.colours, self.classes = fh, frame, with_colours, with_classes
        self.n_vertices, self.n_faces = layout.vertices, layout.faces
        if self.n_vertices > LARGEST:
            raise OutputError(f"{self.n_vertices} vertices: a glTF mesh indexes at most "
                              f"{LARGEST} (use .ply or .h5)")
        sizes = [12 * self.n_vertices, 12 * self.n_vertices]  # positions, normals
        if with_colours:
            sizes.append(4 * self.n_vertices)
        if with_classes:
            sizes.append(FEATURE_STRIDE * self.n_vertices)
        sizes.append(12 * self.n_faces)  # indices
        self.indices_view = len(sizes) - 1
        self.table = property_table_views() if with_classes else []
        sizes += [len(column) for column in self.table]
        self.sizes, offsets, at = sizes, [], 0
        for k, size in enumerate(sizes):
            if k > self.indices_view:  # the property table's columns each start on 8 bytes
                at = (at + ALIGN - 1) // ALIGN * ALIGN
            offsets.append(at)
            at += size
        self.views = np.array(offsets + [_pad(at)], dtype=np.int64)  # the last: the length
        self.extras = extras
        self.lo = np.full(3, np.inf, dtype=np.float32)
        self.hi = np.full(3, -np.inf, dtype=np.float32)
        room = len(self._json(np.full(3, -3.4028235e38), np.full(3, -3.4028235e38))) + JSON_ROOM
        self.json_room = _pad(room)
        self.bin_start = 12 + 8 + self.json_room + 8
        total = self.bin_start + int(self.views[-1])
        if total > LARGEST:
            raise OutputError(f"the glTF file would take {total / 2**30:.1f} GiB, more than "
                              "the 4 GiB a GLB can hold (use .ply or .h5, or --tiles)")
        self.total = total
        fh.truncate(total)

    def _view(self, k: int, first: int, data: np.ndarray) -> None:
        """``data`` (rows) into buffer view ``k`` from its row ``first``."""
        row = data.itemsize * (data.shape[1] if data.ndim == 2 else 1)
        self.fh.seek(self.bin_start + int(self.views[k]) + first * row)
        self.fh.write(np.ascontiguousarray(data).tobytes())

    def part(self, plan, mesh) -> None:
        positions = self.frame.place(mesh.vertices).astype(np.float32)
        if len(positions):
            self.lo = np.minimum(self.lo, positions.min(axis=0))
            self.hi = np.maximum(self.hi, positions.max(axis=0))
        self._view(0, plan.first_vertex, positions)
        self._view(1, plan.first_vertex, unit_normals(mesh))
        if self.colours:
            colours = np.full((mesh.n_vertices, 4), 255, dtype=np.uint8)
            if mesh.colors is not None:
                colours[:, :3] = np.asarray(mesh.colors, dtype=np.uint8)
            self._view(2, plan.first_vertex, colours)
        if self.classes:
            self._view(2 + self.colours, plan.first_vertex,
                       feature_id_bytes(mesh.classes, mesh.n_vertices))
        self.faces(plan.first_face, mesh.triangles)

    def faces(self, first: int, triangles: np.ndarray) -> None:
        triangles = np.asarray(triangles)
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= self.n_vertices):
            raise ValueError(f"a face refers to a vertex past the mesh's {self.n_vertices}")
        self._view(self.indices_view, first, triangles.astype(np.uint32))

    def strips(self, faces) -> None:
        if len(faces):
            self.faces(self.n_faces - len(faces), faces)

    def _json(self, lo, hi) -> bytes:
        n = self.n_vertices
        attributes = {"POSITION": 0, "NORMAL": 1}
        accessors = [
            {"bufferView": 0, "componentType": FLOAT, "count": n, "type": "VEC3",
             "min": [float(v) for v in lo], "max": [float(v) for v in hi]},
            {"bufferView": 1, "componentType": FLOAT, "count": n, "type": "VEC3"}]
        last = self.indices_view

        def view(k, **more):
            return {"buffer": 0, "byteOffset": int(self.views[k]),
                    "byteLength": int(self.sizes[k]), **more}

        views = [view(k, target=ARRAY_BUFFER) for k in range(last)]
        primitive: dict = {}
        if self.colours:
            attributes["COLOR_0"] = 2
            accessors.append({"bufferView": 2, "componentType": UNSIGNED_BYTE,
                              "normalized": True, "count": n, "type": "VEC4"})
        if self.classes:
            k = 2 + self.colours
            views[k]["byteStride"] = FEATURE_STRIDE
            attributes["_FEATURE_ID_0"] = len(accessors)
            primitive["extensions"] = {"EXT_mesh_features": features_extension()}
            accessors.append({"bufferView": k, "componentType": UNSIGNED_BYTE, "count": n,
                              "type": "SCALAR"})
        views.append(view(last, target=ELEMENT_ARRAY_BUFFER))
        views += [view(k) for k in range(last + 1, len(self.sizes))]  # the property table
        accessors.append({"bufferView": last, "componentType": UNSIGNED_INT,
                          "count": 3 * self.n_faces, "type": "SCALAR"})
        gltf = {"asset": {"version": "2.0", "generator": f"mpirecon {__version__}"},
                "scene": 0, "scenes": [{"nodes": [0]}],
                "nodes": [{"mesh": 0, "rotation": Z_UP_TO_Y_UP,
                           "extras": {**self.extras, "origin": list(self.frame.origin)}}],
                "meshes": [{"primitives": [{"attributes": attributes, "indices": len(accessors)
                                            - 1, "mode": TRIANGLES, **primitive}]}],
                "buffers": [{"byteLength": int(self.views[-1])}],
                "bufferViews": views, "accessors": accessors}
        if self.classes:
            gltf["extensionsUsed"] = ["EXT_mesh_features", "EXT_structural_metadata"]
            gltf["extensions"] = {"EXT_structural_metadata": metadata_extension(last + 1)}
        return json.dumps(gltf, separators=(",", ":")).encode("utf-8")

    def finish(self) -> None:
        if self.n_vertices == 0:
            raise OutputError("the mesh has no vertex: a glTF file cannot hold an empty mesh")
        text = self._json(self.lo, self.hi)
        if len(text) > self.json_room:
            raise AssertionError("the glTF JSON outgrew the room kept for it")
        text += b" " * (self.json_room - len(text))  # JSON chunks are padded with spaces
        self.fh.seek(0)
        self.fh.write(struct.pack("<III", MAGIC, VERSION, self.total))
        self.fh.write(struct.pack("<II", self.json_room, JSON_CHUNK) + text)
        self.fh.write(struct.pack("<II", int(self.views[-1]), BIN_CHUNK))
        for k, column in enumerate(self.table, self.indices_view + 1):
            self.fh.seek(self.bin_start + int(self.views[k]))
            self.fh.write(column)


def unit_normals(mesh) -> np.ndarray:
    """The mesh's vertex normals as unit float32 vectors (glTF requires unit normals): the
    vertices of no triangle get +z."""
    normals = (mesh.normals if mesh.normals is not None
               else vertex_normals(mesh.vertices, mesh.triangles))
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    length = np.linalg.norm(normals, axis=1)
    out = np.tile([0.0, 0.0, 1.0], (len(normals), 1))
    good = np.isfinite(length) & (length > 1e-12)
    out[good] = normals[good] / length[good, None]
    return out.astype(np.float32)
