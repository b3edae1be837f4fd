"""The mesh as a 3D Tiles 1.1 tileset (``--3dtiles DIR``), with levels of detail, for CesiumJS
and the other 3D Tiles viewers.

- **Leaves**: one glb per chunk, its full-resolution mesh (the chunk's own, as ``--tiles``
  writes it), written by the rank that holds the chunk.
- **Levels of detail**: a tile of level k covers 2^k x 2^k chunks of the grid. Its mesh is
  its (up to four) children's, each simplified to a quarter of its triangles by quadric
  decimation (pyfqmr) with every open edge kept, put together; the root covers the grid.
  Open edges are the tiles' borders (and the data's): kept exactly at every level (then
  rounded to float32 in each tile's frame, well under a millimetre), no level
  opens a crack between neighbouring tiles, whatever levels a viewer shows side by side. The
  price is that every level carries its borders at full resolution. Each rank simplifies its
  own chunks once and sends each quarter mesh to the rank that builds its parent (the tiles
  of a level dealt round the ranks), so no rank gathers a level: a rank holds the up to four
  quarters of each tile it builds, about one chunk's mesh each.
- **Georeferencing**: vertices go from the store's CRS to longitude, latitude and height above
  the WGS 84 ellipsoid, their gravity-related heights moved by PROJ's geoid grid (heights.py: a
  national grid, else EGM96; the choice in the tileset's extras), then to Earth-centred
  coordinates (EPSG:4978), with pyproj; each tile's positions are float32 less its own centre,
  which its transform puts back (the root's holds its Earth-centred centre, a child's its offset
  from its parent's): float32 rounds to 6e-8 of a tile's half-width (0.03 mm in a 1 km chunk).
  Normals are turned by the projection's local Jacobian at the origin. glTF is y-up: each glb's
  node turns it, and the viewer turns it back (3D Tiles' y-up convention).
- **Errors**: a leaf's geometric error is 0; a tile's is the farthest any of its children's
  vertices lies from its mesh, plus its children's largest.
- ``tileset.json`` is written last, by rank 0: a directory without it is an unfinished run.
"""

from __future__ import annotations

import json
import logging
import os
from types import SimpleNamespace

import numpy as np

from .._version import __version__
from ..atomic import write_atomically
from ..errors import MpireconError, OutputError
from ..geometry.mesh import Mesh, concatenate, loaded, vertex_normals
from ..parallel.collective import first_error
from ..store.crs import epsg_of
from .frame import Frame
from .glb import GlbWriter
from .heights import height_model

log = logging.getLogger(__name__)

TILESET = "tileset.json"
QUARTER = 4  # a level holds about a quarter of its children's triangles
TILE_TAG = 2207  # the quarter meshes sent to the ranks that build their parents


def prepare_3dtiles_dir(directory: str, crs: str) -> None:
    """Rank 0, before any work: a CRS is needed; create the directory and remove an older
    run's tileset.json (rewritten last)."""
    if not crs:
        raise OutputError("--3dtiles needs the store's coordinate system, and this store has "
                          "none: ingest again with --crs EPSG:N")
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create the 3D Tiles directory: {exc}") from exc
    tileset = os.path.join(directory, TILESET)
    if os.path.exists(tileset):
        os.remove(tileset)


class Earth:
    """The store's CRS to Earth-centred coordinates (its heights above ``vertical_datum``
    moved to the ellipsoid: heights.py), less an origin."""

    def __init__(self, crs: str, middle, vertical_datum: str = ""):
        from pyproj import Transformer

        self.crs = crs
        self.heights, self.to_geodetic = height_model(crs, vertical_datum, middle)
        self.to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
        self.middle = [float(v) for v in middle]
        middle = np.asarray(middle, dtype=np.float64)[None, :]
        self.origin = self.ecef(middle)[0]
        step = 1.0  # the projection's Jacobian at the middle, for the normals
        ahead = self.ecef(middle + step * np.eye(3))
        self.jacobian = (ahead - self.origin).T / step

    def ecef(self, xyz: np.ndarray) -> np.ndarray:
        lon, lat, h = self.to_geodetic.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        x, y, z = self.to_ecef.transform(lon, lat, h)
        return np.column_stack([x, y, z])

    def placed(self, mesh: Mesh) -> Mesh:
        """The mesh in Earth-centred coordinates (float64), its normals turned alike."""
        normals = (mesh.normals if mesh.normals is not None
                   else vertex_normals(mesh.vertices, mesh.triangles))
        turned = np.asarray(normals, dtype=np.float64) @ self.jacobian.T
        return Mesh(self.ecef(mesh.vertices), mesh.triangles, mesh.colors, turned, mesh.classes)


def simplified(mesh: Mesh, factor: int = QUARTER) -> Mesh:
    """The mesh with about 1/factor of its triangles (quadric decimation, pyfqmr), every open
    edge kept as it is."""
    import pyfqmr

    if mesh.n_triangles < 4 * factor:
        return mesh
    centre = mesh.vertices.mean(axis=0)  # pyfqmr works in float64, but nearer zero is safer
    s = pyfqmr.Simplify()
    s.setMesh(mesh.vertices - centre, mesh.triangles)
    s.simplify_mesh(target_count=max(mesh.n_triangles // factor, 4), aggressiveness=7,
                    preserve_border=True, verbose=False)
    vertices, faces, _ = s.getMesh()
    vertices = np.asarray(vertices, dtype=np.float64) + centre
    faces = np.asarray(faces, dtype=np.int64)
    colours = classes = None
    if mesh.colors is not None or mesh.classes is not None:
        # each kept vertex takes the colour and the class of the nearest input one
        from scipy.spatial import cKDTree

        _, nearest = cKDTree(mesh.vertices).query(vertices)
        if mesh.colors is not None:
            colours = np.asarray(mesh.colors)[nearest]
        if mesh.classes is not None:
            classes = np.asarray(mesh.classes)[nearest]
    return Mesh(vertices, faces, colours, vertex_normals(vertices, faces), classes)


def farthest(points: np.ndarray, mesh: Mesh) -> float:
    """The largest distance from ``points`` to ``mesh`` (0 without either)."""
    if len(points) == 0 or mesh.n_triangles == 0:
        return 0.0
    from ..geometry.distance import point_to_mesh_distances

    return float(point_to_mesh_distances(mesh, points).max())


def box_volume(lo, hi) -> dict:
    """The axis-aligned box (a 3D Tiles "box", axes along x, y, z) from ``lo`` to ``hi``; a
    millimetre thick at least."""
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-3)
    return {"box": [*map(float, centre), float(half[0]), 0.0, 0.0, 0.0, float(half[1]), 0.0,
                    0.0, 0.0, float(half[2])]}


def union_box(boxes: list[dict]) -> dict:
    """The box holding ``boxes``."""
    b = np.array([box["box"] for box in boxes])
    return box_volume((b[:, 0:3] - b[:, [3, 7, 11]]).min(axis=0),
                      (b[:, 0:3] + b[:, [3, 7, 11]]).max(axis=0))


def tile_file(level: int, ix: int, iy: int) -> str:
    return f"tiles/L{level}-{ix}-{iy}.glb"


def write_glb(path: str, mesh: Mesh, earth: Earth, colours: bool) -> tuple[dict, np.ndarray]:
    """One tile's glb (atomically), from a mesh in the store's CRS, its positions less the
    middle of its Earth-centred box; (its bounding box, that middle), both less the run's
    origin (the root's frame)."""
    placed = earth.placed(mesh)
    layout = SimpleNamespace(vertices=placed.n_vertices, faces=placed.n_triangles)
    lo, hi = placed.vertices.min(axis=0), placed.vertices.max(axis=0)
    centre = (lo + hi) / 2
    frame = Frame(tuple(float(v) for v in centre), float32=True)

    def write(tmp):
        with open(tmp, "w+b") as fh:
            writer = GlbWriter(fh, layout, frame, colours, {}, placed.classes is not None)
            writer.part(SimpleNamespace(first_vertex=0, first_face=0), placed)
            writer.finish()

    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_atomically(path, write)
    return box_volume(lo - earth.origin, hi - earth.origin), centre - earth.origin


def write_3dtiles(comm, directory: str, meshes: dict, grid, crs: str, middle,
                  colours: bool, vertical_datum: str = "") -> dict | None:
    """Collective. ``meshes``: this rank's chunk meshes by chunk id (or MeshOnDisk);
    ``grid``: (nx, ny); ``middle``: the run extent's middle (the same on every rank);
    ``vertical_datum``: the heights' (heights.py; rank 0 logs how they were moved).
    Every rank writes its leaves; each coarser tile is built by one rank (parent_owner) from
    its children's quarter meshes, sent to it. Returns the tileset on rank 0 (None
    elsewhere), for write_tileset once the merged mesh is written too. Raises OutputError on
    every rank."""
    earth, nx = Earth(crs, middle, vertical_datum), grid[0]
    if comm.Get_rank() == 0:
        if earth.heights.warning:
            log.warning("3D Tiles: %s", earth.heights.warning)
        elif earth.heights.grid:
            log.info("3D Tiles: heights moved to the ellipsoid by %s (%s)",
                     earth.heights.grid, earth.heights.description)

    def leaves():
        made, up = {}, {}
        for cid, mesh in sorted(meshes.items()):
            mesh = loaded(mesh)
            if mesh.n_triangles:
                key = (0, cid % nx, cid // nx)
                made[key] = _tile(directory, key, mesh, [], earth, colours)
                up[key[1:]] = _for_parent(mesh, made[key])
        return made, up

    tiles, below = _collectively(comm, directory, leaves)  # this rank's; for their parents
    level, span, across = 0, max(grid), nx
    while span > 1:  # the level above: 2 x 2 tiles of this one in each
        level, span, across = level + 1, (span + 1) // 2, (across + 1) // 2
        arrived = _to_parents(comm, below, lambda key, a=across: parent_owner(key, a, comm))
        made, below = _collectively(comm, directory, _parents, directory, level, arrived,
                                    earth, colours, span > 1)
        tiles.update(made)
    everyone = comm.gather(tiles, root=0)
    if comm.Get_rank() != 0:
        return None
    tiles = {key: tile for part in everyone for key, tile in part.items()}
    return _tileset(tiles, max(tiles, key=lambda k: k[0]), earth)


def _parents(directory, level: int, arrived: dict, earth: Earth, colours: bool,
             upward: bool):
    """The tiles of ``level`` that this rank builds, from the children's items that arrived
    (see _for_parent); with ``upward``, what each sends its own parent."""
    groups: dict = {}
    for (ix, iy), item in sorted(arrived.items()):
        groups.setdefault((ix // 2, iy // 2), []).append(((level - 1, ix, iy), item))
    made, up = {}, {}
    for (px, py), members in sorted(groups.items()):
        key = (level, px, py)
        mesh = concatenate([item[0] for _, item in members])
        made[key] = _tile(directory, key, mesh, [(child, *item[1:]) for child, item in members],
                          earth, colours)
        if upward:
            up[(px, py)] = _for_parent(mesh, made[key])
    return made, up


def parent_owner(key, across: int, comm) -> int:
    """The rank that builds the tile ``key`` = (ix, iy) of a level ``across`` tiles wide: the
    tiles dealt round the ranks row by row, so that no rank gathers a level's meshes (the
    root is rank 0's)."""
    return (key[1] * across + key[0]) % comm.Get_size()


def _collectively(comm, directory: str, work, *args):
    """Collective: ``work(*args)`` on every rank, its result returned; any rank's failure
    raised on every rank."""
    result, error = None, None
    try:
        result = work(*args)
    except (OSError, ValueError, MpireconError) as exc:
        error = f"{directory}: cannot write the 3D tiles: {exc}"
    error = first_error(comm, error)
    if error:
        raise OutputError(error)
    return result


def _tile(directory, key, mesh: Mesh, children, earth: Earth, colours: bool) -> dict:
    """A tile's glb written; the tile. ``children``: (key, how far its vertices stray from
    their quarter, its box, its error) each; the tile's volume holds theirs (3D Tiles asks
    it) and its error is the largest of theirs plus their stray."""
    file = tile_file(*key)
    own, centre = write_glb(os.path.join(directory, file), mesh, earth, colours)
    return {"box": union_box([own] + [c[2] for c in children]), "centre": centre,
            "error": max((c[3] + c[1] for c in children), default=0.0),
            "children": [c[0] for c in children], "file": file}


def _for_parent(mesh: Mesh, tile: dict):
    """What a tile sends its parent: its quarter mesh, how far its vertices lie from that,
    its box and its error."""
    quarter = simplified(mesh)
    return quarter, farthest(mesh.vertices, quarter), tile["box"], tile["error"]


def _to_parents(comm, below: dict, owner) -> dict:
    """Collective: every rank's ``below`` items, each sent to the rank owner((ix // 2,
    iy // 2)) that builds its parent; what this rank received (its own included). One
    message per tile, in the order of the keys, so that each arrives in the order sent."""
    rank = comm.Get_rank()
    held = comm.allgather(sorted(below))
    arrived, requests = {}, []
    for key in sorted(below):
        dest = owner((key[0] // 2, key[1] // 2))
        if dest == rank:
            arrived[key] = below[key]
        else:
            requests.append(comm.isend(below[key], dest=dest, tag=TILE_TAG))
    for source, keys in enumerate(held):
        for key in keys:
            if source != rank and owner((key[0] // 2, key[1] // 2)) == rank:
                arrived[key] = comm.recv(source=source, tag=TILE_TAG)
    for request in requests:
        request.wait()
    return arrived


def _tile_json(tiles, key, parent_centre) -> dict:
    """A tile and its children, each in its own frame: its content's centre, which its
    transform moves to, from its parent's frame (the root's, from the run's origin)."""
    tile = tiles[key]
    centre = np.asarray(tile["centre"], dtype=np.float64)
    box = list(tile["box"]["box"])
    box[0:3] = (np.array(box[0:3]) - centre).tolist()
    x, y, z = (float(v) for v in centre - parent_centre)
    out = {"boundingVolume": {"box": box}, "geometricError": float(tile["error"]),
           "refine": "REPLACE", "content": {"uri": tile["file"]},
           "transform": [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, x, y, z, 1.0]}
    if tile["children"]:
        out["children"] = [_tile_json(tiles, c, centre) for c in sorted(tile["children"])]
    return out


def _tileset(tiles, root, earth: Earth) -> dict:
    # the root's transform from the Earth's centre: the run's origin added to its offset
    body = _tile_json(tiles, root, -np.asarray(earth.origin, dtype=np.float64))
    # The tileset's own error is that of drawing none of it, which a viewer weighs to decide
    # whether it is worth drawing at all: the extent of its box. (Twice the root's error made
    # CesiumJS leave a city block undrawn from 500 m away, a quarter of the screen wide.)
    half = np.array(body["boundingVolume"]["box"])[[3, 7, 11]]
    nothing = float(2.0 * np.linalg.norm(half))
    return {"asset": {"version": "1.1", "generator": f"mpirecon {__version__}"},
            "geometricError": max(nothing, body["geometricError"], 1.0), "root": body,
            # the store's CRS in full, which the transforms left behind (its EPSG code if any),
            # the store point at the root's origin, and how its heights were moved
            "extras": {"crs": earth.crs, "epsg": epsg_of(earth.crs), "origin": earth.middle,
                       "heights": earth.heights.record()}}


def write_tileset(directory: str, tileset: dict) -> None:
    """Rank 0: tileset.json, after every other output (a directory without it is an
    unfinished run's)."""
    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(tileset, fh, indent=1)

    try:
        write_atomically(os.path.join(directory, TILESET), write)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot write {TILESET}: {exc}") from None
