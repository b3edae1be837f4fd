"""The distributed solve's mesh as its slab files (--keepSeparate): one global numbering from the
per-slab files and their shared lists, read in blocks, any index type, and a box cut from the
slab files that reach it alone (synthetic slab files; tests/test_solver_slabs.py has the
solver's own)."""

import builtins
import os

import numpy as np
import pytest
from slabfiles import write_slabs
from test_mesh import grid_mesh

from mpirecon.errors import InputError
from mpirecon.geometry.grid import Box
from mpirecon.geometry.topology import edge_use_counts
from mpirecon.poissonrecon.cut import cut_boxes, cut_mesh
from mpirecon.poissonrecon.slabmesh import (
    cut_slabs,
    read_slab_header,
    slab_offsets,
    slab_path,
    slabs_reaching,
)

EVERYWHERE = Box(-1e9, -1e9, 1e9, 1e9)


def slabbed(tmp_path, slabs=4, n=30, **kw):
    plane = grid_mesh(n=n, size=15.0)
    densities = np.arange(plane.n_vertices, dtype=float)
    x0, x1 = 0.0, 15.0
    boundaries = np.linspace(x0, x1, slabs + 1)[1:-1] + 0.1
    prefix, ranges, merged = write_slabs(tmp_path, plane, densities, boundaries, **kw)
    files = [read_slab_header(slab_path(prefix, i)) for i in range(slabs)]
    return plane, densities, files, ranges, merged


def triangles_of(mesh, triangles):
    return {tuple(sorted(map(tuple, mesh.vertices[t].round(9).tolist()))) for t in triangles}


def test_the_slabs_number_their_vertices_as_the_one_merged_mesh(tmp_path):
    plane, densities, files, ranges, merged = slabbed(tmp_path)
    assert [f.shared_before for f in files][0] == 0 and files[-1].shared_after == 0
    assert all(f.shared_after > 0 for f in files[:-1])
    offsets = slab_offsets(files)
    assert offsets[-1] + files[-1].vertices == plane.n_vertices   # shared vertices once
    (cut,) = cut_slabs(files, offsets, [EVERYWHERE], np.zeros(3))
    np.testing.assert_array_equal(cut.ids, np.arange(plane.n_vertices))
    np.testing.assert_allclose(cut.vertices, plane.vertices[merged], atol=1e-5)
    np.testing.assert_array_equal(cut.densities, densities[merged].astype(np.float32))
    # every triangle once, on the merged numbering
    assert len(cut.triangles) == plane.n_triangles
    assert triangles_of(plane, merged[cut.triangles]) == triangles_of(plane, plane.triangles)


@pytest.mark.parametrize("index, count", [("uint", "int"), ("longlong", "uchar")])
def test_wider_indices_read_alike(tmp_path, index, count):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, _, plain, _, _ = slabbed(tmp_path / "a")
    _, _, wide, _, _ = slabbed(tmp_path / "b", index=index, count=count)
    a = cut_slabs(plain, slab_offsets(plain), [EVERYWHERE], np.zeros(3))[0]
    b = cut_slabs(wide, slab_offsets(wide), [EVERYWHERE], np.zeros(3))[0]
    np.testing.assert_array_equal(a.triangles, b.triangles)
    np.testing.assert_array_equal(a.ids, b.ids)


def test_small_blocks_give_the_same_cut(tmp_path):
    _, _, files, _, _ = slabbed(tmp_path)
    boxes = [Box(2.0, 3.0, 9.0, 11.0), Box(7.0, 0.0, 15.0, 6.0)]
    whole = cut_slabs(files, slab_offsets(files), boxes, np.zeros(3))
    blocks = cut_slabs(files, slab_offsets(files), boxes, np.zeros(3), block=7)
    for a, b in zip(whole, blocks):
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_array_equal(np.sort(a.triangles, axis=0), np.sort(b.triangles, axis=0))


def test_a_box_keeps_the_triangles_wholly_inside_it(tmp_path):
    plane, _, files, _, merged = slabbed(tmp_path)
    box = Box(2.0, 3.0, 9.0, 11.0)
    (cut,) = cut_slabs(files, slab_offsets(files), [box], np.zeros(3))
    inside = box.contains(plane.vertices[:, 0], plane.vertices[:, 1])
    expect = plane.triangles[inside[plane.triangles].all(axis=1)]
    assert triangles_of(plane, merged[cut.triangles]) == triangles_of(plane, expect)
    mesh, dens, ids = cut_mesh(cut, np.zeros(3))
    assert mesh.n_triangles == len(expect) and len(ids) == mesh.n_vertices
    assert (np.diff(ids) > 0).all()                  # the one mesh's order kept


def test_a_box_is_cut_from_the_slabs_that_reach_it_alone(tmp_path, monkeypatch):
    plane, _, files, ranges, _ = slabbed(tmp_path, slabs=5)
    box = Box(0.5, 2.0, 3.5, 12.0)                   # inside the first two slabs
    wanted = slabs_reaching(ranges, box.xmin, box.xmax, 1e-9)
    assert wanted == [0, 1]
    expect, read = cut_boxes(files, ranges, [box], np.zeros(3), 1e-9)
    assert read == [0, 1]
    # the other slabs' files gone, and any open of them an error: the same cut
    for i in range(2, 5):
        os.remove(files[i].path)
    opened = []
    real_open = builtins.open

    def spying_open(path, *args, **kwargs):
        opened.append(os.fspath(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", spying_open)
    (again,), _ = cut_boxes(files, ranges, [box], np.zeros(3), 1e-9)
    monkeypatch.undo()
    assert set(opened) == {files[0].path, files[1].path}
    np.testing.assert_array_equal(again.ids, expect[0].ids)
    np.testing.assert_array_equal(again.triangles, expect[0].triangles)


@pytest.mark.parametrize("order, block", [((0, 1, 2), 1 << 20), ((2, 0, 1), 1 << 20),
                                          ((0, 1, 2), 1), ((1, 0, 2), 2)])
def test_polygons_are_fanned_and_keep_their_edges(tmp_path, order, block):
    # a quad and a pentagon sharing the edge 1-2, and a triangle, in one slab file, in any
    # order (a run of same-size polygons is read at once, up to ``block`` of them)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2.5, 0.5, 0],
                  [2, 1, 0], [5, 5, 0], [6, 5, 0], [5, 6, 0]], dtype=float)
    shapes = [[0, 1, 2, 3], [1, 4, 5, 6, 2], [7, 8, 9]]
    polygons = [shapes[i] for i in order]
    path = str(tmp_path / "mesh.ply.0.ply")
    header = ("ply\nformat binary_little_endian 1.0\ncomment Shared: 0|0\n"
              "element vertex 10\nproperty float x\nproperty float y\nproperty float z\n"
              "property float value\nelement face 3\nproperty list int int vertex_indices\n"
              "end_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode())
        fh.write(np.column_stack([v, np.arange(10.0)]).astype("<f4").tobytes())
        fh.write(np.concatenate([[len(p), *p] for p in polygons]).astype("<i4").tobytes())
    files = [read_slab_header(path)]
    (cut,) = cut_slabs(files, [0], [EVERYWHERE], np.zeros(3), block=block)
    assert len(cut.triangles) == 2 + 3 + 1
    edges, counts = edge_use_counts(cut.triangles)
    polygon_edges = {tuple(sorted((p[i], p[(i + 1) % len(p)])))
                     for p in polygons for i in range(len(p))}
    assert {tuple(e) for e in edges[counts == 1]} == polygon_edges - {(1, 2)}


HEAD = (b"ply\nformat binary_little_endian 1.0\ncomment Shared: 0|0\nelement vertex 3\n"
        b"property float x\nproperty float y\nproperty float z\nproperty float value\n"
        b"element face 1\nproperty list int int vertex_indices\nend_header\n")


@pytest.mark.parametrize("data, pattern", [
    (b"not a ply", "not a PLY"),
    (HEAD.replace(b"binary_little_endian", b"ascii"), "binary_little_endian"),
    (HEAD.replace(b"property float value\n", b""), "expected x y z value"),
    (HEAD.replace(b"list int int", b"list int float"), "list of indices"),
    (HEAD.replace(b"Shared: 0|0", b"Shared: 2|2"), "shared vertices of 3"),
    (HEAD + b"\0" * 20, "too short"),
])
def test_bad_slab_files_are_refused(tmp_path, data, pattern):
    path = tmp_path / "bad.ply"
    path.write_bytes(data)
    with pytest.raises(InputError, match=pattern):
        read_slab_header(str(path))


def test_a_face_past_the_vertices_and_slabs_that_disagree_are_refused(tmp_path):
    path = tmp_path / "m.ply.0.ply"
    path.write_bytes(HEAD + np.zeros(12, "<f4").tobytes()
                     + np.array([3, 0, 1, 7], "<i4").tobytes())
    files = [read_slab_header(str(path))]
    with pytest.raises(InputError, match="not there"):
        cut_slabs(files, [0], [EVERYWHERE], np.zeros(3))
    _, _, slabs, _, _ = slabbed(tmp_path, slabs=3)
    bad = [slabs[1], slabs[0]]                      # out of order: their lists disagree
    with pytest.raises(InputError, match="shares"):
        slab_offsets(bad)
