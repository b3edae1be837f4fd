"""The merged mesh as HDF5 (``-o mesh.h5``), written by all ranks in parallel.

Layout (format "mpirecon-mesh", version 1):
    /vertices  (V, 3) float64      georeferenced coordinates, as in the store
    /faces     (F, 3) int64        vertex indices (int64: a city mesh passes 2^31 vertices)
    /normals   (V, 3) float32      unit vertex normals
    /colors    (V, 3) uint8        only when the input had colour
    /classification (V,) uint8     the LiDAR class of each vertex's nearest points (ASPRS
                                   codes), only when the input had classes
    /chunks    table: id, first_vertex, vertices, first_face, faces (the seam strips are the
               faces from attribute strip_faces_start to the end)
    attributes: format, format_version, crs, grid, merge, strip_faces_start

With parallel h5py every rank writes its own chunks' rows at the offsets of the layout (known
to all ranks from rank 0's exclusive scan over the chunk sizes) and rank 0 writes the strips;
without it, rank 0 receives the chunks one at a time and writes them, as for PLY. Either way the
file is written under a temporary name and renamed only when complete.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..geometry.mesh import Mesh
from ..parallel.h5files import write_hdf5_atomically
from ..parallel.streaming import stream_parts
from ..store.format import mpio_available

MESH_FORMAT = "mpirecon-mesh"
MESH_FORMAT_VERSION = 1
CHUNK_DTYPE = np.dtype([("id", "<i8"), ("first_vertex", "<i8"), ("vertices", "<i8"),
                        ("first_face", "<i8"), ("faces", "<i8")])


def write_merged_h5(comm, path: str, parts, layout, with_colours: bool,
                    attributes: dict, with_classes: bool = False) -> None:
    """Collective. ``layout`` on rank 0 only (None elsewhere). Raises InputError on every rank
    when the file cannot be written; then no file appears under ``path``."""
    rank = comm.Get_rank()
    shape = None
    if rank == 0:
        offsets = {cid: (p.first_vertex, p.first_face) for cid, p in layout.parts.items()}
        table = np.array([(cid, p.first_vertex, p.vertices, p.first_face, p.faces)
                          for cid, p in sorted(layout.parts.items())], dtype=CHUNK_DTYPE)
        shape = (layout.vertices, layout.faces, offsets, table)
    n_vertices, n_faces, offsets, table = comm.bcast(shape, root=0)
    parallel = mpio_available() and comm.Get_size() > 1

    def finish(fh):  # rank 0, once every part is in
        fh["chunks"][...] = table
        _write_strips(fh, layout)

    def write(fh):
        if parallel:
            try:
                for cid, mesh in parts.items():  # a LazyParts makes each part here
                    _write_part(fh, mesh, *offsets[cid])
                    del mesh
            except MemoryError as exc:  # agreed on by write_hdf5_atomically
                return f"rank {rank}: out of memory writing its parts of {path}: {exc}"
            if rank == 0:
                finish(fh)
            return None

        def sink(cid, mesh):
            try:
                _write_part(fh, mesh, *offsets[cid])
            except (OSError, ValueError) as exc:
                return f"{path}: cannot write the mesh: {exc}"
            return None

        error = stream_parts(comm, parts, sink, (with_colours, True, with_classes))
        if error is None and rank == 0:
            finish(fh)
        return error

    write_hdf5_atomically(
        comm, path, parallel,
        lambda fh: _create(fh, n_vertices, n_faces, with_colours, table, attributes,
                           with_classes),
        write, "mesh")


def _create(fh, n_vertices, n_faces, with_colours, table, attributes, with_classes=False):
    fh.attrs["format"] = MESH_FORMAT
    fh.attrs["format_version"] = MESH_FORMAT_VERSION
    for key, value in attributes.items():
        fh.attrs[key] = value
    fh.create_dataset("vertices", (n_vertices, 3), dtype="<f8")
    fh.create_dataset("faces", (n_faces, 3), dtype="<i8")
    fh.create_dataset("normals", (n_vertices, 3), dtype="<f4")
    if with_colours:
        fh.create_dataset("colors", (n_vertices, 3), dtype="u1")
    if with_classes:
        fh.create_dataset("classification", (n_vertices,), dtype="u1")
    fh.create_dataset("chunks", (len(table),), dtype=CHUNK_DTYPE)
    fh.attrs["strip_faces_start"] = int(table["faces"].sum())


def _write_part(fh, mesh: Mesh, first_vertex: int, first_face: int) -> None:
    nv, nf = mesh.n_vertices, mesh.n_triangles
    if nv:
        fh["vertices"][first_vertex:first_vertex + nv] = mesh.vertices
        fh["normals"][first_vertex:first_vertex + nv] = mesh.normals
        if "colors" in fh:
            fh["colors"][first_vertex:first_vertex + nv] = mesh.colors
        if "classification" in fh:
            fh["classification"][first_vertex:first_vertex + nv] = (
                mesh.classes if mesh.classes is not None else 1)
    if nf:
        fh["faces"][first_face:first_face + nf] = mesh.triangles


def _write_strips(fh, layout) -> None:
    strips = layout.strip_faces
    if len(strips):
        fh["faces"][layout.faces - len(strips):] = strips


def read_mesh_h5(path: str) -> Mesh:
    import h5py

    with h5py.File(path, "r") as fh:
        if fh.attrs.get("format") != MESH_FORMAT:
            raise InputError(f"{path}: not an mpirecon mesh (no format attribute "
                             f"{MESH_FORMAT!r})")
        version = int(fh.attrs.get("format_version", -1))
        if version != MESH_FORMAT_VERSION:
            raise InputError(f"{path}: mesh format version {version}; this mpirecon reads "
                             f"version {MESH_FORMAT_VERSION}")
        return Mesh(fh["vertices"][...], fh["faces"][...],
                    fh["colors"][...] if "colors" in fh else None, fh["normals"][...],
                    fh["classification"][...] if "classification" in fh else None)
