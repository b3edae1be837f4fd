"""Welding seam vertices, laying the chunks out in the merged mesh, and the merged mesh's
figures put together from per-chunk pieces, on synthetic meshes."""

import numpy as np
import pytest
from test_mesh import grid_mesh
from test_seams import orientation_flips, sphere

from mpirecon.geometry.borders import seam_curves
from mpirecon.geometry.clip import clip_to_box
from mpirecon.geometry.grid import Box, interior_seams, make_grid
from mpirecon.geometry.mesh import Mesh, concatenate, keep_triangles
from mpirecon.geometry.topology import edge_use_counts
from mpirecon.merge.layout import finalize_part, global_indices, plan_layout
from mpirecon.merge.quality import merged_quality, part_quality
from mpirecon.merge.seams import fill_corner_holes, zip_seam
from mpirecon.merge.weld import (
    apply_welds,
    border_edge_uses,
    left_open,
    plan_welds,
    seam_positions,
    weld_candidates,
)

SEAMS_2X2 = [(0, 1, "xmax", "xmin"), (2, 3, "xmax", "xmin"), (0, 2, "ymax", "ymin"),
             (1, 3, "ymax", "ymin")]


def components(mesh):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e, _ = edge_use_counts(mesh.triangles)
    n = mesh.n_vertices
    return connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])),
                                           shape=(n, n)), directed=False)[0]


def stitch(parts, chunks, seams, tolerance, weld, rows=None):
    """What the pipeline does with the chunks: zip, fill corners, weld, lay out, finalize.
    ``rows``: a list that receives a figure row per seam (what stays open on its plane)."""
    curves, strips = {}, []
    for a, b, side, other in seams:
        value = getattr(chunks[a].core, side)
        ca, cb = seam_curves(parts[a], a, side, value), seam_curves(parts[b], b, other, value)
        curves.setdefault(a, {})[side] = ca
        curves.setdefault(b, {})[other] = cb
        strips += zip_seam(ca, cb, tolerance).triangles
        if rows is not None:
            rows.append({"chunks": [a, b], "axis": side[0], "at": value})
    corner = {(cid, int(i)) for cid, p in enumerate(parts)
              for i in np.flatnonzero((p.vertices[:, 0] == 5.0) & (p.vertices[:, 1] == 5.0))}
    strips += fill_corner_holes(strips, corner)
    positions = seam_positions(curves)
    reps = plan_welds(weld_candidates(strips, positions, weld)) if weld > 0 else {}
    uses = border_edge_uses(curves, reps)
    strips = apply_welds(strips, reps, uses)
    if rows is not None:
        left_open(rows, curves, reps, strips, uses)
    layout = plan_layout({c: (p.n_vertices, p.n_triangles) for c, p in enumerate(parts)},
                         reps, strips)
    final = [finalize_part(p, layout.parts[c]) for c, p in enumerate(parts)]
    merged = concatenate([Mesh(f.vertices, np.zeros((0, 3), np.int64)) for f in final])
    merged.triangles = np.concatenate([f.triangles for f in final] + [layout.strip_faces])
    strip_positions = {layout.global_index(*v): p for v, p in positions.items() if v not in reps}
    return merged, layout, reps, strip_positions


def pieces_of(parts, layout, on_seam_of, seams):
    return [part_quality(p, on_seam_of(p), global_indices(p.n_vertices, layout.parts[c]), c,
                         seams) for c, p in enumerate(parts)]


def direct_figures(mesh, seams):
    from mpirecon.merge.quality import seam_figures

    f = seam_figures(mesh, seams)
    return {"open_edges": f["boundary_edges"],
            "open_edges_near_seams": f["boundary_edges_near_seams"],
            "non_manifold_edges": f["non_manifold_edges"], "components": components(mesh)}


def plane_in_four(same_tessellation: bool):
    chunks = make_grid((0.0, 0.0, 10.0, 10.0), 2, 2, 0.1)
    parts = []
    for c, n in zip(chunks, [10, 10, 10, 10] if same_tessellation else [10, 7, 13, 9]):
        m = grid_mesh(n, 12.0, origin=(-1.0, -1.0))
        if not same_tessellation:
            m.vertices[:, 2] = 0.01 * c.id
        parts.append(clip_to_box(m, c.core))
    return chunks, parts


def on_seam_2x2(mesh):
    return (mesh.vertices[:, 0] == 5.0) | (mesh.vertices[:, 1] == 5.0)


def test_identical_sides_weld_into_one_surface_without_strips():
    chunks, parts = plane_in_four(same_tessellation=True)
    merged, layout, reps, _ = stitch(parts, chunks, SEAMS_2X2, 0.5, weld=1e-9)
    assert len(layout.strip_faces) == 0  # every strip triangle collapsed
    # one vertex per grid point: no seam vertex is doubled
    assert len(np.unique(merged.vertices[:, :2], axis=0)) == merged.n_vertices
    assert components(merged) == 1
    e, c = edge_use_counts(merged.triangles)
    mid = merged.vertices[e[c == 1]].mean(axis=1)
    assert ((mid[:, 0] == 0) | (mid[:, 0] == 10) | (mid[:, 1] == 0) | (mid[:, 1] == 10)).all()
    assert (c <= 2).all() and orientation_flips(merged) == 0
    # the corner vertex is one vertex, shared by four chunks
    assert ((merged.vertices[:, 0] == 5.0) & (merged.vertices[:, 1] == 5.0)).sum() == 1


def test_different_sides_weld_where_close_and_strip_the_rest():
    chunks, parts = plane_in_four(same_tessellation=False)
    merged, layout, reps, _ = stitch(parts, chunks, SEAMS_2X2, 0.5, weld=0.05)
    assert reps and len(layout.strip_faces) > 0
    for (c, _), (target_chunk, _) in reps.items():
        assert target_chunk < c  # welded onto the lower chunk's vertex
    e, c = edge_use_counts(merged.triangles)
    mid = merged.vertices[e[c == 1]].mean(axis=1)
    assert ((mid[:, 0] == 0) | (mid[:, 0] == 10) | (mid[:, 1] == 0) | (mid[:, 1] == 10)).all()
    assert (c <= 2).all() and orientation_flips(merged) == 0
    assert components(merged) == 1


@pytest.mark.parametrize("hole", [False, True])
def test_what_stays_open_on_a_seam_plane_is_counted_as_the_merged_mesh_shows(hole):
    """A plane cut in two, each half with its own tessellation; with ``hole``, the right half
    lacks a patch that reaches the seam, so part of the left half's border there has nothing
    to be zipped to. The seam row's counts are the merged mesh's open edges on the plane."""
    chunks = make_grid((0.0, 0.0, 10.0, 10.0), 2, 1, 0.1)
    parts = []
    for c, n in zip(chunks, [10, 13]):
        m = grid_mesh(n, 12.0, origin=(-1.0, -1.0))
        m.vertices[:, 2] = 0.01 * c.id
        if hole and c.id == 1:
            centre = m.vertices[m.triangles].mean(axis=1)
            m = keep_triangles(m, ~((centre[:, 0] < 6.5) & (np.abs(centre[:, 1] - 5.0) < 1.5)))
        parts.append(clip_to_box(m, c.core))
    rows = []
    merged, *_ = stitch(parts, chunks, [(0, 1, "xmax", "xmin")], 0.5, weld=0.05, rows=rows)
    e, c = edge_use_counts(merged.triangles)
    open_edges = e[c == 1]
    on_plane = (merged.vertices[open_edges][:, :, 0] == 5.0).all(axis=1)
    row = rows[0]
    assert row["open_border_edges"] + row["open_strip_edges"] == on_plane.sum()
    if hole:
        assert row["open_border_edges"] >= 2 and row["open_strip_edges"] == 2
    else:
        assert row["open_border_edges"] == 0 and row["open_strip_edges"] == 0


def test_weld_moves_a_vertex_by_at_most_the_tolerance():
    chunks, parts = plane_in_four(same_tessellation=False)
    tolerance = 0.05
    _, layout, reps, _ = stitch(parts, chunks, SEAMS_2X2, 0.5, weld=tolerance)
    for (c, i), (tc, ti) in reps.items():
        assert np.linalg.norm(parts[c].vertices[i] - parts[tc].vertices[ti]) <= tolerance


def test_welds_never_join_two_vertices_of_one_chunk():
    a, b, c = (0, 1), (1, 1), (0, 2)
    # b is close to two vertices of chunk 0: only the nearer one is welded
    reps = plan_welds([(0.01, a, b), (0.02, b, c)])
    assert reps == {b: a}


def test_sphere_cut_in_two_is_watertight_after_welding():
    left = clip_to_box(sphere(20), Box(-5.0, -5.0, 0.0, 5.0))
    right = clip_to_box(sphere(31), Box(0.0, -5.0, 5.0, 5.0))
    chunks = [type("C", (), {"core": Box(-5.0, -5.0, 0.0, 5.0)})(),
              type("C", (), {"core": Box(0.0, -5.0, 5.0, 5.0)})()]
    merged, layout, reps, _ = stitch([left, right], chunks, [(0, 1, "xmax", "xmin")], 0.2,
                                     weld=0.05)
    e, c = edge_use_counts(merged.triangles)
    assert reps and (c == 2).all() and orientation_flips(merged) == 0
    assert components(merged) == 1


@pytest.mark.parametrize("same", [True, False])
@pytest.mark.parametrize("weld", [0.0, 0.05])
def test_merged_figures_from_pieces_equal_the_whole_mesh(same, weld):
    chunks, parts = plane_in_four(same_tessellation=same)
    # a hole near a seam and one away from it, so open edges are counted on both paths
    for p in parts:
        cen = p.vertices[p.triangles].mean(axis=1)
        hole = ((np.abs(cen[:, 0] - 4.6) < 0.5) & (np.abs(cen[:, 1] - 2.0) < 0.5)
                | (np.abs(cen[:, 0] - 8.0) < 0.5) & (np.abs(cen[:, 1] - 8.0) < 0.5))
        p.triangles = p.triangles[~hole]
    seams = interior_seams(([0.0, 5.0, 10.0], [0.0, 5.0, 10.0]))
    merged, layout, reps, positions = stitch(parts, chunks, SEAMS_2X2, 0.5, weld)
    pieces = pieces_of(parts, layout, on_seam_2x2, seams)
    figures = merged_quality(pieces, layout.strip_faces, positions, seams)
    assert figures == direct_figures(merged, seams)
    assert figures["open_edges_near_seams"] > 0


def test_a_strip_never_takes_a_third_triangle_on_a_folded_seam_edge():
    """Where a chunk's surface folds along its seam plane, an edge lying in the plane has two
    of the chunk's own triangles; chunk.seam_folds finds it and apply_welds keeps strips off."""
    from mpirecon.geometry.borders import seam_folds

    chunk = make_grid((0.0, 0.0, 10.0, 10.0), 2, 1, 0.1)[0]  # core x up to 5, xmax a seam
    # a roof triangle and a wall triangle hanging down from the same edge on x = 5
    v = np.array([[5.0, 1.0, 0.0], [5.0, 2.0, 0.0], [4.0, 1.5, 0.0], [5.0, 1.5, -1.0]])
    mesh = Mesh(v, np.array([[0, 1, 2], [1, 0, 3]]))
    assert seam_folds(mesh, chunk, 2, 1) == [(0, 1)]
    taken = border_edge_uses({}, {}, [((0, 0), (0, 1))])
    strip = [((0, 0), (0, 1), (1, 7)), ((0, 1), (1, 8), (1, 7))]
    assert apply_welds(strip, {}, taken) == [strip[1]]
