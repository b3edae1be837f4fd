"""Exact clipping of a triangle mesh by axis-aligned planes.

Triangles that cross a plane are split; the new vertices lie exactly on the plane (their
coordinate on that axis is set to the plane's value, not interpolated), so two neighbouring
chunks clipped at their shared plane have boundary polylines that lie exactly in it: the seam
stitcher matches them there. A cut edge gets one new vertex, shared by the two triangles on
either side of it, so the clipped mesh stays connected.
"""

from __future__ import annotations

import numpy as np

from .grid import Box
from .mesh import Mesh, keep_triangles


def clip_half_space(mesh: Mesh, axis: int, value: float, keep_below: bool) -> Mesh:
    """Keep the part of the mesh with coordinate[axis] <= value (keep_below) or >= value."""
    if mesh.n_triangles == 0:
        return mesh
    s = mesh.vertices[:, axis] - value
    if not keep_below:
        s = -s
    inside = s <= 0
    tri_in = inside[mesh.triangles]
    n_in = tri_in.sum(axis=1)
    if np.all(n_in == 3):
        return mesh
    whole = n_in == 3
    cut = (n_in == 1) | (n_in == 2)
    if not cut.any():
        return keep_triangles(mesh, whole)

    tris = mesh.triangles[cut]
    tin = tri_in[cut]
    # rotate each cut triangle (keeping its winding) so that the odd vertex comes first:
    # for one vertex inside, the inside one; for two inside, the outside one
    odd = np.where(tin.sum(axis=1) == 1, np.argmax(tin, axis=1), np.argmin(tin, axis=1))
    rot = (odd[:, None] + np.arange(3)[None, :]) % 3
    tris = np.take_along_axis(tris, rot, axis=1)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    one_inside = tin.sum(axis=1) == 1

    # one new vertex per cut edge (a-b and a-c of each rotated triangle), shared by neighbours
    edges = np.concatenate([np.stack([a, b], 1), np.stack([a, c], 1)])
    key = np.sort(edges, axis=1)
    unique, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    u, v = unique[:, 0], unique[:, 1]
    su, sv = s[u], s[v]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(su != sv, su / (su - sv), 0.0)
    t = np.clip(t, 0.0, 1.0)
    new_vertices = mesh.vertices[u] + t[:, None] * (mesh.vertices[v] - mesh.vertices[u])
    new_vertices[:, axis] = value
    # an endpoint already on the plane is the cut point itself: reuse it, add nothing
    on_u, on_v = su == 0, sv == 0
    base = mesh.n_vertices
    new_index = base + np.cumsum(~(on_u | on_v)) - 1
    edge_vertex = np.where(on_u, u, np.where(on_v, v, new_index))
    added = new_vertices[~(on_u | on_v)]
    n = len(tris)
    ab, ac = edge_vertex[inverse[:n]], edge_vertex[inverse[n:]]

    # one inside (a): triangle (a, ab, ac); two inside (b, c): quad (ab, b, c, ac)
    t1 = np.stack([a, ab, ac], 1)[one_inside]
    two = ~one_inside
    t2a = np.stack([ab[two], b[two], c[two]], 1)
    t2b = np.stack([ab[two], c[two], ac[two]], 1)
    pieces = np.concatenate([mesh.triangles[whole], t1, t2a, t2b]).astype(np.int64)
    degenerate = ((pieces[:, 0] == pieces[:, 1]) | (pieces[:, 1] == pieces[:, 2])
                  | (pieces[:, 0] == pieces[:, 2]))
    colors = None
    if mesh.colors is not None:
        cu, cv = mesh.colors[u].astype(float), mesh.colors[v].astype(float)
        new_colors = np.rint(cu + t[:, None] * (cv - cu)).astype(np.uint8)
        colors = np.concatenate([mesh.colors, new_colors[~(on_u | on_v)]])
    normals = None
    if mesh.normals is not None:
        nu, nv = mesh.normals[u].astype(float), mesh.normals[v].astype(float)
        new_normals = nu + t[:, None] * (nv - nu)
        new_normals /= np.maximum(np.linalg.norm(new_normals, axis=1, keepdims=True), 1e-12)
        normals = np.concatenate([mesh.normals, new_normals[~(on_u | on_v)].astype(np.float32)])
    classes = None
    if mesh.classes is not None:  # a vertex made on an edge: the class of its nearer end
        new_classes = np.where(t < 0.5, mesh.classes[u], mesh.classes[v])
        classes = np.concatenate([mesh.classes, new_classes[~(on_u | on_v)]])
    grown = Mesh(np.concatenate([mesh.vertices, added]), pieces, colors, normals, classes)
    return keep_triangles(grown, ~degenerate)


def clip_to_box(mesh: Mesh, box: Box) -> Mesh:
    """The part of the mesh inside the box's x-y rectangle (all z), cut exactly at its sides."""
    mesh = clip_half_space(mesh, 0, box.xmin, keep_below=False)
    mesh = clip_half_space(mesh, 0, box.xmax, keep_below=True)
    mesh = clip_half_space(mesh, 1, box.ymin, keep_below=False)
    return clip_half_space(mesh, 1, box.ymax, keep_below=True)
