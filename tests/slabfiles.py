"""A mesh written as the distributed solver writes it with --keepSeparate: one PLY per slab along
x, each slab's vertices its own plus those it shares with its neighbours (the previous slab's
last ones first, the next slab's last), faces in local indices, the header comment
``Shared: before|after``. For tests of poissonrecon/slabmesh.py and cut.py without the solver."""

from __future__ import annotations

import numpy as np


def write_slabs(directory, mesh, densities, boundaries, index="int", count="int"):
    """Slab files ``directory/mesh.ply.i.ply`` of ``mesh`` cut at the x ``boundaries`` (each
    triangle in the slab of its centroid). Returns (their paths' prefix, each slab's x-range,
    the merged numbering: old vertex index of each global id)."""
    edges = np.concatenate([[-np.inf], np.sort(boundaries), [np.inf]])
    centroid_x = mesh.vertices[mesh.triangles].mean(axis=1)[:, 0]
    slab_of = np.searchsorted(edges, centroid_x, side="right") - 1
    used = [np.unique(mesh.triangles[slab_of == s]) for s in range(len(edges) - 1)]
    shared = [np.intersect1d(a, b) for a, b in zip(used, used[1:])]
    for s in range(len(used) - 2):
        assert not len(np.intersect1d(used[s], used[s + 2])), "slabs too thin for this mesh"
    prefix = str(directory / "mesh.ply")
    merged, ranges = [], []
    for s, vertices in enumerate(used):
        before = shared[s - 1] if s else np.zeros(0, np.int64)
        after = shared[s] if s < len(shared) else np.zeros(0, np.int64)
        own = np.setdiff1d(vertices, np.concatenate([before, after]))
        order = np.concatenate([before, own, after]).astype(np.int64)
        merged.extend(order[len(before):].tolist())  # the shared ones: numbered before
        local = np.full(mesh.n_vertices, -1, np.int64)
        local[order] = np.arange(len(order))
        faces = local[mesh.triangles[slab_of == s]]
        _write(f"{prefix}.{s}.ply", mesh.vertices[order], densities[order], faces,
               (len(before), len(after)), index, count)
        x = mesh.vertices[order, 0]
        ranges.append((float(x.min()), float(x.max())) if len(x) else (0.0, 0.0))
    return prefix, ranges, np.array(merged, dtype=np.int64)


def _write(path, vertices, densities, faces, shared, index, count):
    types = {"int": "<i4", "uint": "<u4", "longlong": "<i8", "uchar": "u1"}
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment Shared: {shared[0]}|{shared[1]}\n"
              f"element vertex {len(vertices)}\n"
              "property float x\nproperty float y\nproperty float z\nproperty float value\n"
              f"element face {len(faces)}\nproperty list {count} {index} vertex_indices\n"
              "end_header\n")
    rows = np.column_stack([vertices, densities]).astype("<f4")
    record = np.dtype([("n", types[count]), ("v", types[index], (3,))])
    face_rows = np.empty(len(faces), dtype=record)
    face_rows["n"], face_rows["v"] = 3, faces
    with open(path, "wb") as fh:
        fh.write(header.encode())
        fh.write(rows.tobytes())
        fh.write(face_rows.tobytes())
