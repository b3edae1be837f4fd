"""Clipping, seam zipping and corner filling on synthetic meshes."""

import numpy as np
import pytest
from test_mesh import grid_mesh

from mpirecon.geometry.borders import seam_curves
from mpirecon.geometry.clip import clip_half_space, clip_to_box
from mpirecon.geometry.grid import Box, make_grid
from mpirecon.geometry.mesh import Mesh, concatenate
from mpirecon.geometry.topology import boundary_edges, chains_from_edges, non_manifold_edge_count
from mpirecon.merge.seams import fill_corner_holes, zip_seam


def area(mesh):
    e1 = mesh.vertices[mesh.triangles[:, 1]] - mesh.vertices[mesh.triangles[:, 0]]
    e2 = mesh.vertices[mesh.triangles[:, 2]] - mesh.vertices[mesh.triangles[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum()


def merged(parts, strips):
    offsets = np.cumsum([0] + [p.n_vertices for p in parts])
    m = concatenate(parts)
    extra = np.array([[offsets[c] + i for c, i in t] for t in strips],
                     dtype=np.int64).reshape(-1, 3)
    return Mesh(m.vertices, np.concatenate([m.triangles, extra]))


def orientation_flips(mesh):
    """Directed edges used twice: where two neighbouring triangles disagree on orientation."""
    t = mesh.triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    _, counts = np.unique(directed, axis=0, return_counts=True)
    return int((counts > 1).sum())


def sphere(resolution, radius=1.0):
    import open3d as o3d
    s = o3d.geometry.TriangleMesh.create_sphere(radius, resolution)
    return Mesh(np.asarray(s.vertices), np.asarray(s.triangles, dtype=np.int64))


def test_clip_is_exact_and_keeps_the_mesh_connected():
    mesh = grid_mesh(10, 10.0)
    box = Box(2.35, 1.5, 7.77, 8.01)
    clipped = clip_to_box(mesh, box)
    assert area(clipped) == pytest.approx(box.width * box.height, rel=1e-12)
    assert non_manifold_edge_count(clipped) == 0
    assert orientation_flips(clipped) == 0
    # the new border lies exactly on the box's sides
    border = np.unique(boundary_edges(clipped))
    x, y = clipped.vertices[border, 0], clipped.vertices[border, 1]
    on_side = (x == box.xmin) | (x == box.xmax) | (y == box.ymin) | (y == box.ymax)
    assert on_side.all()


def test_clip_handles_vertices_on_the_plane_without_degenerate_triangles():
    mesh = grid_mesh(4, 4.0)
    clipped = clip_half_space(mesh, 0, 2.0, keep_below=True)  # a grid line: no triangle cut
    assert clipped.n_triangles == mesh.n_triangles // 2
    t = clipped.triangles
    assert not ((t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])).any()


def test_chains_follow_directed_edges_and_close_loops():
    chains = chains_from_edges(np.array([[0, 1], [1, 2], [2, 3], [10, 11], [11, 12], [12, 10]]))
    as_lists = sorted(c.tolist() for c in chains)
    assert as_lists == [[0, 1, 2, 3], [10, 11, 12, 10]]


def test_plane_cut_in_four_is_stitched_without_inner_holes():
    chunks = make_grid((0.0, 0.0, 10.0, 10.0), 2, 2, 0.1)
    parts = []
    for c, n in zip(chunks, [10, 7, 13, 9]):  # every chunk its own tessellation and offset
        m = grid_mesh(n, 12.0, origin=(-1.0, -1.0))
        m.vertices[:, 2] = 0.01 * c.id
        parts.append(clip_to_box(m, c.core))
    strips = []
    for a, b, side, other in [(0, 1, "xmax", "xmin"), (2, 3, "xmax", "xmin"),
                              (0, 2, "ymax", "ymin"), (1, 3, "ymax", "ymin")]:
        value = getattr(chunks[a].core, side)
        result = zip_seam(seam_curves(parts[a], a, side, value),
                          seam_curves(parts[b], b, other, value), 0.5)
        assert result.unmatched_vertices == 0 and result.largest_gap <= 0.02 + 1e-12
        strips += result.triangles
    corner = {(cid, int(i)) for cid, p in enumerate(parts)
              for i in np.flatnonzero((p.vertices[:, 0] == 5.0) & (p.vertices[:, 1] == 5.0))}
    strips += fill_corner_holes(strips, corner)
    mesh = merged(parts, strips)
    mid = mesh.vertices[boundary_edges(mesh)].mean(axis=1)
    outer = ((mid[:, 0] == 0) | (mid[:, 0] == 10) | (mid[:, 1] == 0) | (mid[:, 1] == 10))
    assert outer.all()  # the only open edges are the square's outer border
    assert non_manifold_edge_count(mesh) == 0
    assert orientation_flips(mesh) == 0


def test_sphere_cut_in_two_is_watertight_after_stitching():
    left = clip_to_box(sphere(20), Box(-5.0, -5.0, 0.0, 5.0))
    right = clip_to_box(sphere(31), Box(0.0, -5.0, 5.0, 5.0))
    assert len(boundary_edges(left)) > 0 and len(boundary_edges(right)) > 0
    result = zip_seam(seam_curves(left, 0, "xmax", 0.0), seam_curves(right, 1, "xmin", 0.0), 0.2)
    mesh = merged([left, right], result.triangles)
    assert len(boundary_edges(mesh)) == 0
    assert non_manifold_edge_count(mesh) == 0
    assert orientation_flips(mesh) == 0
    assert 0 < result.largest_gap < 0.1


def test_gaps_beyond_tolerance_stay_open():
    a = clip_to_box(grid_mesh(10, 10.0), Box(0.0, 0.0, 5.0, 10.0))
    b = grid_mesh(10, 10.0)
    b.vertices[:, 2] = 2.0  # a 2 m step: not the same surface
    b = clip_to_box(b, Box(5.0, 0.0, 10.0, 10.0))
    result = zip_seam(seam_curves(a, 0, "xmax", 5.0), seam_curves(b, 1, "xmin", 5.0), 0.5)
    assert result.triangles == [] and result.unmatched_vertices > 0


def _kd_plane(lines, tessellations, z_step=0.01):
    """A plane over (0, 0)-(10, 10) cut by a k-d grid (2 columns, each with its own rows),
    every chunk with its own tessellation and height; its seams as the pipeline finds them."""
    from mpirecon.geometry.borders import seam_borders

    chunks = make_grid((0.0, 0.0, 10.0, 10.0), 2, 2, 0.1, lines)
    parts, curves, corners = [], {}, {}
    for c, n in zip(chunks, tessellations):
        m = grid_mesh(n, 12.0, origin=(-1.0, -1.0))
        m.vertices[:, 2] = z_step * c.id
        part = clip_to_box(m, c.core)
        seams, chunk_corners = seam_borders(part, c, 2, 2)
        curves[c.id] = seams
        for key, vertices in chunk_corners.items():
            corners.setdefault(key, set()).update(vertices)
        parts.append(part)
    return chunks, parts, curves, corners


@pytest.mark.parametrize("rows", [(6.0, 3.5), (3.5, 6.0), (5.0, 5.0)])
def test_kd_grid_with_t_junctions_is_stitched_without_inner_holes(rows):
    """Where a column's row line meets the column line between two of the other column's
    chunks (a T junction of a k-d split), the column seam is zipped as one (both of the left
    column's chunks against both of the right's) and the small hole at the T is filled."""
    from mpirecon.merge.stitch import stitch_grid

    lines = (np.array([0.0, 5.0, 10.0]), np.array([[0.0, rows[0], 10.0], [0.0, rows[1], 10.0]]))
    chunks, parts, curves, corners = _kd_plane(lines, [10, 7, 13, 9])
    strips, figures = stitch_grid(curves, corners, 2, 2, 0.5, lines)
    assert [f["axis"] for f in figures].count("x") == (1 if rows[0] != rows[1] else 2)
    mesh = merged(parts, strips)
    mid = mesh.vertices[boundary_edges(mesh)].mean(axis=1)
    outer = np.isclose(mid[:, :2], 0, atol=1e-9) | np.isclose(mid[:, :2], 10, rtol=0, atol=1e-9)
    assert outer.any(axis=1).all(), mid[~outer.any(axis=1)]  # only the outer border is open
    assert non_manifold_edge_count(mesh) == 0
    assert orientation_flips(mesh) == 0
