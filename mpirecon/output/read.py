"""Reading a triangle mesh back: PLY (mpirecon's, or any triangle PLY) or mpirecon's HDF5 mesh."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..geometry.mesh import Mesh
from .ply import vertex_dtype


def ply_origin(path: str) -> np.ndarray:
    """The origin a PLY's vertices were written less (its "mpirecon origin" comment), or 0."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16).split(b"end_header", 1)[0].decode("ascii", "replace")
    for line in head.splitlines():
        words = line.split()
        if words[:3] == ["comment", "mpirecon", "origin"] and len(words) >= 6:
            try:
                return np.array([float(w) for w in words[3:6]])
            except ValueError:
                break
    return np.zeros(3)


def read_mesh(path: str) -> Mesh:
    """Read a triangle mesh: PLY (this module's output, or any triangle PLY; one written less
    an origin comes back in the store's coordinates) or mpirecon's HDF5 mesh (.h5, .hdf5)."""
    from ..store.inputs import read_ply

    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file")
    if path.lower().endswith((".h5", ".hdf5")):
        from .mesh_h5 import read_mesh_h5

        return read_mesh_h5(path)

    elements = read_ply(path)
    v = elements.get("vertex")
    if v is None:
        v = np.zeros(0, dtype=vertex_dtype(False))
    vertices = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64).reshape(-1, 3)
    vertices += ply_origin(path)  # a file written less an origin (--float32, frame.py)
    faces = elements.get("face", np.zeros((0, 3), dtype=np.int64))
    colors = normals = None
    names = set(v.dtype.names or ())
    if {"red", "green", "blue"} <= names:
        colors = np.column_stack([v["red"], v["green"], v["blue"]]).astype(np.uint8)
    if {"nx", "ny", "nz"} <= names:
        normals = np.column_stack([v["nx"], v["ny"], v["nz"]]).astype(np.float32)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"{path}: faces refer to vertices the file does not have "
                         f"({len(vertices)} vertices, largest index {faces.max()})")
    classes = np.asarray(v["classification"], np.uint8) if "classification" in names else None
    return Mesh(vertices, faces, colors, normals, classes)
