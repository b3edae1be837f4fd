"""Issue 22: every output format reopened by another library, with the vertices it holds, and
the coordinate system carried from the LAS files to each output. The merged mesh of two real
Montpellier tiles (Lambert-93 in their WKT) is written once per format by ``mpirecon merge``
from one work directory, so every file holds the same mesh: the float64 PLY is the
reference."""

from __future__ import annotations

import glob
import json
import os
import subprocess

import h5py
import numpy as np
import pytest
from conftest import run_mpirecon

from mpirecon.geometry.mesh import Mesh
from mpirecon.geometry.topology import boundary_edges
from mpirecon.output.read import read_mesh
from mpirecon.store.crs import epsg_of, same_crs
from mpirecon.store.format import read_meta
from mpirecon.store.ingest import ingest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TILES = sorted(glob.glob(os.path.join(REPO, "examples", "data", "montpellier", "*.laz")))
VALIDATE = os.path.join(REPO, "scripts", "gltf_validate.js")


@pytest.fixture(scope="module")
def merged(tmp_path_factory):
    """(folder, store, merge(name, *flags) -> path): a work directory of the two tiles' chunks,
    and a merge of it into any output."""
    out = tmp_path_factory.mktemp("outputs")
    store = str(out / "mont.h5")
    ingest(TILES[:2], store, vertical_datum="EPSG:5720")  # the tiles' heights are IGN69's
    work = str(out / "work")
    proc = run_mpirecon(["reconstruct", store, "--grid", "2x2", "--depth", "7", "--threads",
                         "1", "--solver", "open3d", "--workdir", work, "--chunks", "0,1,2,3"],
                        n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]

    def merge(name, *flags):
        path = str(out / name)
        proc = run_mpirecon(["merge", work, "-o", path, "--threads", "1", *flags], n=2)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return path

    return out, store, merge


@pytest.fixture(scope="module")
def reference(merged):
    return read_mesh(merged[2]("mesh.ply"))


def nearest_majority(vertices, store, sample=3000):
    """(sampled vertex rows, the class of each one's 8 nearest points of the whole store by
    majority, ties to the nearest of the tied): the rule, written here with a Counter, apart
    from surface/classes.py's."""
    from collections import Counter

    from scipy.spatial import cKDTree

    with h5py.File(store) as f:
        points, codes = f["points/xyz"][...], f["points/classification"][...]
    rows = np.random.default_rng(7).choice(len(vertices), min(sample, len(vertices)),
                                           replace=False)
    _, nearest = cKDTree(points).query(vertices[rows], k=8)
    expected = []
    for near in nearest:
        votes = Counter(codes[near].tolist())
        most = max(votes.values())
        expected.append(next(int(codes[i]) for i in near if votes[int(codes[i])] == most))
    return rows, np.array(expected)


def test_every_vertex_of_the_ply_carries_the_class_of_its_nearest_points(merged, reference):
    """The merged PLY's vertex property "classification", against the rule applied here to
    the whole store: the chunk's own points, which the run used, hold every vertex's nearest
    points (a tie between equally near points may fall either way: at most 0.1%)."""
    assert reference.classes is not None and reference.classes.dtype == np.uint8
    rows, expected = nearest_majority(reference.vertices, merged[1])
    assert (reference.classes[rows] == expected).mean() > 0.999
    assert {2, 6} <= set(np.unique(reference.classes))  # ground and buildings at least


def comment_origin(comments) -> np.ndarray:
    line = next(c for c in comments if c.startswith("mpirecon origin "))
    return np.array([float(v) for v in line.split()[2:5]])


@pytest.mark.slow
def test_glb_passes_the_khronos_validator_and_opens_in_two_libraries(merged, reference):
    import pygltflib
    import trimesh

    path = merged[2]("mesh.glb")
    proc = subprocess.run(["node", VALIDATE, path], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(proc.stdout.splitlines()[-1])
    assert (result["errors"], result["warnings"]) == (0, 0), result["messages"]
    gltf = pygltflib.GLTF2().load(path)
    extras = gltf.nodes[0].extras
    assert extras["epsg"] == 2154 and same_crs(extras["crs"], read_meta(merged[1]).crs)
    accessor = gltf.accessors[gltf.meshes[0].primitives[0].attributes.POSITION]
    view = gltf.bufferViews[accessor.bufferView]
    blob = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    positions = np.frombuffer(blob, dtype="<f4").reshape(-1, 3)
    assert positions.dtype == np.float32 and len(positions) == reference.n_vertices
    # float32 less an origin near the data: a millimetre of the float64 coordinates
    assert np.abs(positions + np.array(extras["origin"]) - reference.vertices).max() < 1e-3
    # the classes as EXT_mesh_features feature IDs into an EXT_structural_metadata table
    primitive = gltf.meshes[0].primitives[0]
    assert set(gltf.extensionsUsed) == {"EXT_mesh_features", "EXT_structural_metadata"}
    assert primitive.extensions["EXT_mesh_features"]["featureIds"][0]["propertyTable"] == 0
    ids = glb_accessor(gltf, primitive.attributes._FEATURE_ID_0, "u1", 4)[:, 0]
    np.testing.assert_array_equal(ids, reference.classes)
    assert glb_class_names(gltf)[6] == "Building" and glb_class_names(gltf)[2] == "Ground"
    mesh = trimesh.load(path, force="mesh", process=False)
    assert len(mesh.vertices) == reference.n_vertices
    assert len(mesh.faces) == reference.n_triangles
    # the node turns the z-up mesh y-up: trimesh's y is the store's height
    assert np.allclose(mesh.vertices[:, 1], positions[:, 2], atol=1e-4)


@pytest.mark.slow
def test_obj_opens_in_trimesh(merged, reference):
    import trimesh

    path = merged[2]("mesh.obj")
    with open(path) as fh:
        comments = [line[2:].strip() for line in fh if line.startswith("#")][:10]
    mesh = trimesh.load(path, force="mesh", process=False)
    assert np.abs(mesh.vertices + comment_origin(comments) - reference.vertices).max() < 1e-5
    np.testing.assert_array_equal(mesh.faces, reference.triangles)
    assert "crs EPSG:2154" in comments
    with open(os.path.splitext(path)[0] + ".prj") as fh:
        assert epsg_of(fh.read()) == 2154


@pytest.mark.slow
def test_float32_ply_opens_in_plyfile_and_open3d(merged, reference):
    import open3d as o3d
    import plyfile

    path = merged[2]("mesh32.ply", "--float32")
    ply = plyfile.PlyData.read(path)
    vertex = ply["vertex"]
    assert vertex["x"].dtype == np.float32
    xyz = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    assert np.abs(xyz + comment_origin(ply.comments) - reference.vertices).max() < 1e-3
    faces = np.vstack(ply["face"]["vertex_indices"])
    np.testing.assert_array_equal(faces, reference.triangles)
    assert "crs EPSG:2154" in ply.comments
    with open(os.path.splitext(path)[0] + ".prj") as fh:  # the whole CRS, beside it
        assert same_crs(fh.read(), read_meta(merged[1]).crs)
    # mpirecon's own reader (preview, evaluate) puts the origin back
    assert np.abs(read_mesh(path).vertices - reference.vertices).max() < 1e-3
    mesh = o3d.io.read_triangle_mesh(path)
    assert len(mesh.vertices) == reference.n_vertices
    assert len(mesh.triangles) == reference.n_triangles
    # the float64 PLY as it was: georeferenced, no origin
    assert plyfile.PlyData.read(merged[2]("mesh.ply"))["vertex"]["x"].dtype == np.float64


@pytest.mark.slow
def test_hdf5_mesh_opens_in_meshio_through_its_xdmf(merged, reference):
    import meshio

    path = merged[2]("mesh.h5")
    sidecar = os.path.splitext(path)[0] + ".xdmf"
    mesh = meshio.read(sidecar)
    np.testing.assert_array_equal(mesh.points, reference.vertices)
    np.testing.assert_array_equal(mesh.cells_dict["triangle"], reference.triangles)
    assert mesh.point_data["normals"].shape == (reference.n_vertices, 3)
    # the vertices' classes, as the PLY's (checked against the points above)
    np.testing.assert_array_equal(mesh.point_data["classification"].ravel(), reference.classes)
    with h5py.File(path) as f:
        assert same_crs(f.attrs["crs"], read_meta(merged[1]).crs)
        np.testing.assert_array_equal(f["classification"][...], reference.classes)


def test_a_crs_in_geotiff_keys_is_read_and_two_spellings_are_one(tmp_path):
    import laspy
    import pyproj

    rng = np.random.default_rng(0)
    paths = []
    for i, (version, spelling) in enumerate([("1.2", None), ("1.4", "WKT1_GDAL"),
                                             ("1.4", "WKT2_2019")]):
        header = laspy.LasHeader(point_format=3 if version == "1.2" else 6, version=version)
        if spelling is None:  # LAS 1.2: the CRS as GeoTIFF keys
            header.add_crs(pyproj.CRS.from_epsg(2154))
        else:
            header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(
                pyproj.CRS.from_epsg(2154).to_wkt(spelling)))
        las = laspy.LasData(header)
        xyz = rng.uniform([770000 + 50 * i, 6277000, 20], [770050 + 50 * i, 6277050, 30],
                          (2000, 3))
        las.x, las.y, las.z = xyz.T
        paths.append(str(tmp_path / f"t{i}.las"))
        las.write(paths[-1])
    meta = ingest(paths, str(tmp_path / "s.h5"))  # not refused as mixed
    assert epsg_of(meta.crs) == 2154
    assert {epsg_of(s["crs"]) for s in meta.sources} == {2154}
    info = run_mpirecon(["info", str(tmp_path / "s.h5")])
    assert "EPSG:2154" in info.stdout


@pytest.mark.slow
def test_a_geotiff_key_crs_and_colours_reach_every_output(tmp_path):
    """A LAS 1.2 survey with its CRS in GeoTIFF keys and RGB colours: every output records
    the CRS in full (a .prj beside PLY, OBJ and glb; the .h5's attribute; the glb's and the
    tileset's extras) and the glb and every 3D tile carry the colours."""
    import laspy
    import pygltflib
    import pyproj

    rng = np.random.default_rng(5)
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.add_crs(pyproj.CRS.from_epsg(2154))
    header.offsets, header.scales = [770000, 6277000, 0], [0.001, 0.001, 0.001]
    las = laspy.LasData(header)
    xy = rng.uniform(0, 60, (30000, 2))
    las.x, las.y = 770000 + xy[:, 0], 6277000 + xy[:, 1]
    las.z = 20 + 2 * np.sin(xy[:, 0] / 6) + rng.normal(0, 0.02, len(xy))
    las.red, las.green, las.blue = (np.full(len(xy), 200 * 256), (xy[:, 0] * 1000).astype(int),
                                    np.full(len(xy), 30 * 256))
    las.write(str(tmp_path / "survey.las"))
    store = str(tmp_path / "s.h5")
    meta = ingest([str(tmp_path / "survey.las")], store)
    assert epsg_of(meta.crs) == 2154 and meta.has_colours
    work = str(tmp_path / "work")
    proc = run_mpirecon(["reconstruct", store, "--grid", "2x2", "--depth", "6", "--threads",
                         "1", "--solver", "open3d", "--workdir", work, "--chunks", "0,1,2,3"],
                        n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name, flags in (("m.ply", []), ("m.obj", []), ("m.h5", []),
                        ("m.glb", ["--3dtiles", str(tmp_path / "t3d")])):
        proc = run_mpirecon(["merge", work, "-o", str(tmp_path / name), "--threads", "1",
                             *flags], n=2)
        assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("m.ply", "m.obj", "m.glb"):
        with open(tmp_path / (os.path.splitext(name)[0] + ".prj")) as fh:
            assert same_crs(fh.read(), meta.crs), name
    with h5py.File(tmp_path / "m.h5", "r") as f:
        assert same_crs(f.attrs["crs"], meta.crs)
    tileset = json.load(open(tmp_path / "t3d" / "tileset.json"))
    assert tileset["extras"]["epsg"] == 2154 and same_crs(tileset["extras"]["crs"], meta.crs)
    assert list(tileset_schema().iter_errors(tileset)) == []
    glbs = [str(tmp_path / "m.glb"), *glob.glob(str(tmp_path / "t3d" / "tiles" / "*.glb"))]
    assert len(glbs) == 1 + 5  # the mesh; four leaves and a root
    for path in glbs:
        gltf = pygltflib.GLTF2().load(path)
        attributes = gltf.meshes[0].primitives[0].attributes
        assert attributes.COLOR_0 is not None, path
        rgba = glb_accessor(gltf, attributes.COLOR_0, np.uint8, 4)
        assert abs(rgba[:, 0].astype(float).mean() - 200) < 3, path  # red is 200 everywhere
        assert abs(rgba[:, 2].astype(float).mean() - 30) < 3, path
    assert same_crs(pygltflib.GLTF2().load(glbs[0]).nodes[0].extras["crs"], meta.crs)


@pytest.mark.parametrize("output,flags,words", [
    ("m.glb", ["--origin", "none"], "float32 vertices need an origin"),
    ("m.h5", ["--float32"], "the .h5 mesh keeps the store's float64"),
    ("m.ply", ["--origin", "1,2"], "--origin must be auto, none or X,Y,Z")])
def test_a_frame_that_does_not_fit_the_output_is_refused(tmp_path, output, flags, words):
    proc = run_mpirecon(["reconstruct", os.path.join(REPO, "no-such-store.h5"), "-o",
                         str(tmp_path / output), *flags])
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert not os.listdir(tmp_path)


def test_ingest_crs_gives_inputs_without_one_their_system(tmp_path):
    from mpirecon.errors import InputError

    xyz = np.random.default_rng(1).uniform([770000, 6277000, 20], [770050, 6277050, 30],
                                           (3000, 3))
    np.save(tmp_path / "bare.npy", xyz)  # NPY records no CRS
    meta = ingest([str(tmp_path / "bare.npy")], str(tmp_path / "a.h5"), crs="EPSG:2154")
    assert epsg_of(meta.crs) == 2154 and epsg_of(read_meta(str(tmp_path / "a.h5")).crs) == 2154
    # a LAS that records Lambert-93 agrees with --crs EPSG:2154, not with UTM 31N
    ingest([TILES[0], str(tmp_path / "bare.npy")], str(tmp_path / "b.h5"), crs="EPSG:2154")
    with pytest.raises(InputError, match="--crs says WGS 84 / UTM zone 31N .* records RGF93"):
        ingest([TILES[0]], str(tmp_path / "c.h5"), crs="EPSG:32631")
    with pytest.raises(InputError, match="not a coordinate system PROJ knows"):
        ingest([str(tmp_path / "bare.npy")], str(tmp_path / "d.h5"), crs="EPSG:99999999")
    assert not (tmp_path / "c.h5").exists() and not (tmp_path / "d.h5").exists()


def test_ingest_records_the_epsg_code_that_runs_write_without_asking_proj(tmp_path):
    """PROJ's identification of a system takes 0.2-0.3 s: ingest does it once and the store
    keeps the code (0 where there is none); a store from before that is identified on use."""
    from mpirecon.store.crs import store_epsg

    xyz = np.random.default_rng(1).uniform([770000, 6277000, 20], [770050, 6277050, 30],
                                           (3000, 3))
    np.save(tmp_path / "bare.npy", xyz)
    ingest([str(tmp_path / "bare.npy")], str(tmp_path / "a.h5"), crs="EPSG:2154")
    meta = read_meta(str(tmp_path / "a.h5"))
    assert meta.epsg == 2154 and store_epsg(meta) == 2154
    ingest([str(tmp_path / "bare.npy")], str(tmp_path / "none.h5"))
    meta = read_meta(str(tmp_path / "none.h5"))
    assert meta.crs == "" and meta.epsg == 0 and store_epsg(meta) is None
    with h5py.File(tmp_path / "a.h5", "r+") as f:  # as an older ingest left it
        del f.attrs["crs_epsg"]
    meta = read_meta(str(tmp_path / "a.h5"))
    assert meta.epsg is None and store_epsg(meta) == 2154


def tileset_schema():
    """A validator of 3D Tiles 1.1's tileset.schema.json (tests/data/3dtiles-schema), its
    references found by file name."""
    import jsonschema
    from referencing import Registry, Resource

    root = os.path.join(REPO, "tests", "data", "3dtiles-schema")
    files = {name: os.path.join(d, name) for d, _, names in os.walk(root) for name in names
             if name.endswith(".schema.json")}

    def retrieve(uri):
        with open(files[uri.rsplit("/", 1)[-1]]) as fh:
            return Resource.from_contents(json.load(fh))

    with open(files["tileset.schema.json"]) as fh:
        schema = json.load(fh)
    return jsonschema.Draft202012Validator(schema, registry=Registry(retrieve=retrieve))


def glb_accessor(gltf, index, dtype, width) -> np.ndarray:
    """A pygltflib glb's accessor ``index``, as stored, in rows of ``width``."""
    view = gltf.bufferViews[gltf.accessors[index].bufferView]
    data = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    return np.frombuffer(data, dtype=dtype).reshape(-1, width)


def glb_class_names(gltf) -> list[str]:
    """The names column of a pygltflib glb's property table, read from its buffer views."""
    table = gltf.extensions["EXT_structural_metadata"]["propertyTables"][0]["properties"]
    blob = gltf.binary_blob()

    def view(k):
        v = gltf.bufferViews[k]
        return blob[v.byteOffset:v.byteOffset + v.byteLength]

    text = view(table["name"]["values"])
    offsets = np.frombuffer(view(table["name"]["stringOffsets"]), "<u4")
    return [text[a:b].decode() for a, b in zip(offsets[:-1], offsets[1:])]


def glb_classes(path) -> np.ndarray:
    """A glb's feature IDs (the vertices' classes), as stored."""
    import pygltflib

    gltf = pygltflib.GLTF2().load(path)
    return glb_accessor(gltf, gltf.meshes[0].primitives[0].attributes._FEATURE_ID_0, "u1",
                        4)[:, 0]


def glb_arrays(path):
    """(positions, triangles) of a glb's one primitive, as stored (pygltflib)."""
    import pygltflib

    gltf = pygltflib.GLTF2().load(path)
    primitive = gltf.meshes[0].primitives[0]
    return (glb_accessor(gltf, primitive.attributes.POSITION, "<f4", 3),
            glb_accessor(gltf, primitive.indices, "<u4", 3))


@pytest.fixture(scope="module")
def tileset_dir(merged):
    """The 3D Tiles tileset of the merged mesh (2x2 chunks: four leaves under one root), and
    the merge's report beside it."""
    folder = merged[0] / "tiles3d"
    merged[2]("mesh-3dtiles.ply", "--3dtiles", str(folder), "--report",
              str(merged[0] / "tiles3d-report.json"))
    return folder


@pytest.mark.slow
def test_3d_tiles_are_valid_georeferenced_and_crack_free_at_every_level(merged, reference,
                                                                       tileset_dir):
    from pyproj import Transformer
    from scipy.spatial import cKDTree

    out, store, merge = merged
    folder = tileset_dir
    tileset = json.load(open(folder / "tileset.json"))
    assert tileset["asset"]["version"] == "1.1"
    assert list(tileset_schema().iter_errors(tileset)) == []  # 3D Tiles 1.1's own schema
    files = sorted(glob.glob(str(folder / "tiles" / "*.glb")))
    proc = subprocess.run(["node", VALIDATE, *files], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr
    for line in proc.stdout.splitlines():
        result = json.loads(line)
        assert (result["errors"], result["warnings"]) == (0, 0), result
    root = tileset["root"]
    levels: dict = {}

    def walk(tile, depth, parent):
        transform = np.array(tile["transform"]).reshape(4, 4).T  # column-major
        assert np.allclose(transform[:3, :3], np.eye(3))  # a translation: the tile's centre
        centre = parent + transform[:3, 3]
        positions, triangles = glb_arrays(str(folder / tile["content"]["uri"]))
        # stored Earth-centred less the tile's centre (float32 near zero): the glb's node
        # turns them y-up, as glTF wants, and a 3D Tiles viewer turns them back
        box = np.array(tile["boundingVolume"]["box"])
        assert np.all(np.abs(positions - box[:3]) <= box[[3, 7, 11]] + 1e-3)  # inside its box
        assert np.abs(positions).max() <= box[[3, 7, 11]].max() + 1e-3  # and near its zero
        levels.setdefault(depth, []).append((positions.astype(np.float64) + centre, triangles))
        classes.setdefault(depth, []).append(glb_classes(str(folder / tile["content"]["uri"])))
        for child in tile.get("children", []):
            assert child["geometricError"] < tile["geometricError"]
            walk(child, depth + 1, centre)
        if not tile.get("children"):
            assert tile["geometricError"] == 0.0

    classes: dict = {}
    walk(root, 0, np.zeros(3))
    assert sorted(levels) == [0, 1] and len(levels[1]) == 4  # 2x2 chunks: leaves and a root
    # georeferenced: the leaves back in Lambert-93, less the geoid's undulation that raised
    # their IGN69 heights to the ellipsoid (EGM96: no IGN69 grid is installed), lie on the
    # merged mesh's vertices
    assert tileset["extras"]["heights"]["grid"] == "egm96_15.gtx"
    geodetic = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    plane = Transformer.from_crs("EPSG:4979", read_meta(store).crs, always_xy=True)
    leaves = np.vstack([ecef for ecef, _ in levels[1]])
    lon, lat, h = geodetic.transform(leaves[:, 0], leaves[:, 1], leaves[:, 2])
    x, y, _ = plane.transform(lon, lat, h)
    z = h - egm96_undulations(lon, lat)
    gap, nearest = cKDTree(reference.vertices).query(np.column_stack([x, y, z]))
    assert np.percentile(gap, 99) < 0.01
    # each leaf vertex has its class in the merged mesh; the root keeps the classes of the
    # vertices it keeps (each of its vertices: its nearest leaf vertex's)
    leaf_classes = np.concatenate(classes[1])
    assert (leaf_classes == reference.classes[nearest]).mean() > 0.999
    root_vertices = np.vstack([ecef for ecef, _ in levels[0]])
    _, near_leaf = cKDTree(leaves).query(root_vertices)
    assert np.array_equal(np.concatenate(classes[0]), leaf_classes[near_leaf])
    # crack-free: every level keeps the leaves' open edges (borders and holes), so no two
    # neighbouring tiles of any levels open a gap between them; each tile's float32 frame
    # rounds its copy of an edge apart from another's by well under a millimetre
    edges = {depth: open_edge_middles(tiles) for depth, tiles in levels.items()}
    assert len(edges[0]) == len(edges[1]) > 100
    for a, b in ((0, 1), (1, 0)):
        gap, _ = cKDTree(edges[a]).query(edges[b])
        assert gap.max() < 1e-3
    n_root = sum(len(t) for _, t in levels[0])
    assert n_root < 0.5 * sum(len(t) for _, t in levels[1])  # the root is coarser


def egm96_undulations(lon, lat) -> np.ndarray:
    """EGM96's geoid undulation at each place, by PROJ's vgridshift on its grid."""
    from test_heights import egm96_undulation

    return np.array([egm96_undulation(a, b) for a, b in zip(lon, lat)])


def open_edge_middles(tiles) -> np.ndarray:
    """The middles of the open edges of a level's tiles ((Earth-centred positions,
    triangles) each); a border between two tiles, or two parts of one, is there twice."""
    return np.array([np.mean([positions[a], positions[b]], axis=0)
                     for positions, triangles in tiles
                     for a, b in boundary_edges(Mesh(positions, triangles))])


@pytest.mark.slow
def test_3d_tiles_levels_are_built_across_the_ranks_to_the_same_bytes(tmp_path):
    """A 4x4 grid has three levels, the middle one of four tiles, dealt round the ranks that
    build them: merged on 1 and on 3 ranks, every file of the tileset is the same."""
    store = str(tmp_path / "mont.h5")
    ingest(TILES[:2], store)
    work = str(tmp_path / "work")
    proc = run_mpirecon(["reconstruct", store, "--grid", "4x4", "--depth", "7", "--threads",
                         "1", "--solver", "open3d", "--workdir", work, "--chunks",
                         ",".join(map(str, range(16)))], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    files = {}
    for n in (1, 3):
        folder = tmp_path / f"tiles-{n}"
        proc = run_mpirecon(["merge", work, "-o", str(tmp_path / f"m{n}.ply"), "--threads",
                             "1", "--3dtiles", str(folder)], n=n)
        assert proc.returncode == 0, proc.stderr[-3000:]
        files[n] = {os.path.relpath(p, folder): open(p, "rb").read()
                    for p in glob.glob(str(folder / "**" / "*.*"), recursive=True)}
    assert sorted(files[1]) == sorted(files[3])
    assert {name for name in files[1] if name.startswith("tiles/L1-")} == {
        f"tiles/L1-{x}-{y}.glb" for x in (0, 1) for y in (0, 1)}
    assert "tiles/L2-0-0.glb" in files[1]
    for name in files[1]:
        assert files[1][name] == files[3][name], name


def test_the_tiles_of_a_level_are_dealt_round_the_ranks():
    from types import SimpleNamespace

    from mpirecon.output.tiles3d import parent_owner

    comm = SimpleNamespace(Get_size=lambda: 3)
    owners = [parent_owner((x, y), 4, comm) for y in range(4) for x in range(4)]
    assert owners == [i % 3 for i in range(16)]
    assert parent_owner((0, 0), 1, comm) == 0  # the root: rank 0's


def tiles_readers():
    """scripts/viewers/serve.py: the tileset served to CesiumJS and loaders.gl."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "tiles_readers", os.path.join(REPO, "scripts", "viewers", "serve.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_3d_tiles_load_in_loaders_gl(tileset_dir):
    """loaders.gl's 3D Tiles loader (Node) reads the tileset and parses every tile's glb to
    the same vertices and triangles as the file holds, in the tree tileset.json describes."""
    read = tiles_readers().loaders_gl_read(str(tileset_dir))
    tileset = json.load(open(tileset_dir / "tileset.json"))
    assert read["version"] == "1.1"  # (a reading that fails raises in loaders_gl_read)
    expected = {}

    def walk(tile, depth):
        expected[tile["content"]["uri"]] = (depth, tile["geometricError"])
        for child in tile.get("children", []):
            walk(child, depth + 1)

    walk(tileset["root"], 0)
    seen = {t["url"].split("/tileset/", 1)[1]: t for t in read["tiles"]}
    assert sorted(seen) == sorted(expected)
    for uri, tile in seen.items():
        depth, error = expected[uri]
        assert (tile["depth"], tile["geometricError"]) == (depth, pytest.approx(error))
        assert tile["refine"] == 2  # loaders.gl's REPLACE
        positions, triangles = glb_arrays(str(tileset_dir / uri))
        assert (tile["vertices"], tile["triangles"]) == (len(positions), len(triangles))
        assert tile["vertices"] > 1000
        # the feature IDs (the classes) and the property table, as loaders.gl decodes them
        stored = np.bincount(glb_classes(str(tileset_dir / uri)), minlength=256)
        ids = {int(k): v for k, v in tile["featureIds"].items()}
        assert ids == {k: int(n) for k, n in enumerate(stored) if n}
        table = tile["propertyTable"]
        assert table["count"] == 256 and table["code"] == list(range(256))
        assert (table["name"][2], table["name"][6]) == ("Ground", "Building")
    def transforms(tile):
        yield tile["content"]["uri"], tile["transform"]
        for child in tile.get("children", []):
            yield from transforms(child)

    for uri, transform in transforms(tileset["root"]):
        assert seen[uri]["transform"] == pytest.approx(transform)


@pytest.mark.slow
def test_3d_tiles_open_in_cesiumjs_at_montpellier_and_switch_levels(tileset_dir, tmp_path):
    """CesiumJS (npm) in headless Chromium (Debian's chromium-headless-shell), on a page served
    from here on the loopback address, opens the tileset with nothing failing, places it at
    Montpellier, draws it (the pictures with and without it differ), and swaps the root for
    the leaves as the camera moves in."""
    readers = tiles_readers()
    seen = readers.cesium_views(str(tileset_dir), str(tmp_path), classes_m=150.0)
    assert "error" not in seen and seen["failures"] == [] and seen["errors"] == []
    assert 43.55 < seen["lat"] < 43.65 and 3.80 < seen["lon"] < 3.95  # Montpellier
    tileset = json.load(open(tileset_dir / "tileset.json"))
    root = tileset["root"]
    # CesiumJS puts the root where the tileset says (its bounding sphere's centre at the
    # height pyproj gives its box's centre), and there the survey's height plus the geoid's
    # undulation is that height: the point lies within the survey's heights (every leaf
    # vertex is checked to 1 cm: test_3d_tiles_are_valid_georeferenced_and_crack_free_...)
    from pyproj import Transformer

    geodetic = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    transform = np.array(root["transform"]).reshape(4, 4).T
    centre = transform[:3, 3] + np.array(root["boundingVolume"]["box"][:3])
    lon, lat, h = geodetic.transform(*centre)
    assert seen["height"] == pytest.approx(h, abs=0.5)
    survey = h - egm96_undulations([lon], [lat])[0]
    z = read_meta(str(tileset_dir.parent / "mont.h5")).bbox[2::3]
    assert z[0] < survey < z[1], (survey, z)
    heights = tileset["extras"]["heights"]
    report = json.load(open(tileset_dir.parent / "tiles3d-report.json"))
    assert heights["grid"] == report["resolved"]["heights"]["grid"] == "egm96_15.gtx"
    assert heights["vertical_datum"] == "EPSG:5720" and "fr_ign_RAF20.tif" in heights["warning"]
    root_file = os.path.basename(root["content"]["uri"])
    leaves = sorted(os.path.basename(c["content"]["uri"]) for c in root["children"])
    far, middle, near, nearest = seen["views"]
    for view in seen["views"]:
        assert view["loaded"] and view["errors"] == [], view
        drawn = readers.drawn_fraction(view["screenshot"], view["without"])
        assert drawn > (0.002 if view is far else 0.02), (view["range"], drawn)  # not blank
    assert far["drawn"] == [root_file] and middle["drawn"] == [root_file]  # coarse from afar
    assert near["drawn"] == leaves and nearest["drawn"] == leaves  # the leaves from near
    # styled by class (the tiles' property "code"): buildings red, ground green, vegetation
    # blue, each a share of the picture that the same view unstyled does not have
    styled = readers.class_fractions(seen["classes"]["screenshot"])
    plain = readers.class_fractions(seen["plain"]["screenshot"])
    assert seen["classes"]["loaded"] and seen["classes"]["errors"] == []
    for name in ("building", "ground", "vegetation"):
        assert styled[name] > 0.01 and plain[name] < 0.001, (name, styled, plain)


def test_3d_tiles_of_a_store_without_a_crs_are_refused_before_any_work(tmp_path):
    np.save(tmp_path / "bare.npy", np.random.default_rng(2).uniform(0, 50, (3000, 3)))
    store = str(tmp_path / "bare.h5")
    ingest([str(tmp_path / "bare.npy")], store)
    proc = run_mpirecon(["reconstruct", store, "-o", str(tmp_path / "m.ply"), "--3dtiles",
                         str(tmp_path / "tiles")], n=2)
    assert proc.returncode != 0 and "ingest again with --crs EPSG:N" in proc.stderr
    assert not (tmp_path / "m.ply").exists() and not (tmp_path / "tiles").exists()
