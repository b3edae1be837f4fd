"""The distributed solve's mesh, one PLY per slab (the server's --keepSeparate), read a slab and
a block at a time: no process ever holds the whole mesh, nor a whole slab.

Slab i's client writes it as MESH.ply.i.ply (solver patch level 6; upstream's server wrote
every slab's file itself): float32 x, y, z and density per vertex, then its polygons in local
indices (int32, or uint32 / int64 once a slab passes 2^31 vertices). Its first
``shared_before`` vertices are the previous slab's last ``shared_after`` ones, the same
vertices (the two sides averaged, the result written into both), in the same order; the
header says so in a comment ``Shared: before|after``. Numbering every slab's vertices from
``offset = sum over the earlier slabs of (vertices - shared_after)`` gives each
vertex one global id, the id it would have in the one merged mesh the server can also write:
so the weld by identity (merge/weld.shared_vertex_reps) works across slabs unchanged.

Slab i's vertices lie in its x-range of partitions (the server's log says where); a rank reads
only the slabs that reach its chunks' padded boxes, streaming vertices and faces in blocks and
keeping what falls inside each box: its memory is its own share.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

BLOCK = 1 << 20            # vertices or faces read at a time
HEADER_BYTES = 4096        # a slab file's header is a few hundred bytes
VERTEX_DTYPE = np.dtype("<f4")
# the solver's names (PlyFile.inl) of the integer types a face list may use
INDEX_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
               "short": "<i2", "int16": "<i2", "ushort": "<u2", "uint16": "<u2",
               "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
               "longlong": "<i8", "int64": "<i8", "ulonglong": "<u8", "uint64": "<u8"}
_SHARED = re.compile(r"^comment Shared: (\d+)\|(\d+)\s*$")


@dataclass(frozen=True)
class SlabFile:
    path: str
    vertices: int
    faces: int
    shared_before: int       # its first vertices: the previous slab's last
    shared_after: int        # its last vertices: the next slab's first
    data_start: int          # bytes: where the vertices begin
    count_dtype: str         # of each polygon's corner count
    index_dtype: str         # of the polygons' vertex indices

    @property
    def faces_start(self) -> int:
        return self.data_start + self.vertices * 4 * VERTEX_DTYPE.itemsize


def slab_path(mesh: str, slab: int) -> str:
    """Where slab ``slab`` of the mesh ``mesh`` is written (--keepSeparate)."""
    return f"{mesh}.{slab}.ply"


def read_slab_header(path: str) -> SlabFile:
    """A slab file's header, checked: binary little-endian, x y z value float vertices, a list
    of int, uint or int64 indices per face, and its shared-vertex comment."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEADER_BYTES)
            while b"end_header\n" not in head and len(head) < (1 << 20):
                more = fh.read(HEADER_BYTES)
                if not more:
                    break
                head += more
    except OSError as exc:
        raise InputError(f"{path}: cannot read the solver's slab mesh: {exc}") from None
    if not head.startswith(b"ply\n") or b"end_header\n" not in head:
        raise InputError(f"{path}: not a PLY file with a header the solver writes")
    end = head.index(b"end_header\n") + len(b"end_header\n")
    vertex_props, counts, element, shared = [], {}, None, (0, 0)
    count_dtype = index_dtype = None
    for line in head[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        found = _SHARED.match(line)
        if found:
            shared = (int(found.group(1)), int(found.group(2)))
        if words[:1] == ["format"] and words[1:2] != ["binary_little_endian"]:
            raise InputError(f"{path}: {line!r}, expected binary_little_endian")
        if words[:1] == ["element"]:
            element = words[1]
            counts[element] = int(words[2])
        elif words[:1] == ["property"] and element == "vertex":
            if words[1] != "float":
                raise InputError(f"{path}: vertex property {line!r} is not float")
            vertex_props.append(words[-1])
        elif words[:1] == ["property"] and element == "face":
            if words[1] != "list" or words[2] not in INDEX_TYPES or words[3] not in INDEX_TYPES:
                raise InputError(f"{path}: face property {line!r}, expected a list of indices")
            count_dtype, index_dtype = INDEX_TYPES[words[2]], INDEX_TYPES[words[3]]
    if vertex_props != ["x", "y", "z", "value"]:
        raise InputError(f"{path}: vertex properties {vertex_props}, expected x y z value")
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    if nf and index_dtype is None:
        raise InputError(f"{path}: faces without a vertex_indices list")
    if shared[0] + shared[1] > nv:
        raise InputError(f"{path}: {sum(shared)} shared vertices of {nv}")
    slab = SlabFile(path, nv, nf, shared[0], shared[1], end, count_dtype or "<i4",
                    index_dtype or "<i4")
    if os.path.getsize(path) < slab.faces_start:
        raise InputError(f"{path}: {os.path.getsize(path)} bytes, too short for {nv} vertices")
    return slab


def slab_offsets(slabs: list[SlabFile]) -> list[int]:
    """Each slab's first global vertex id (the merged numbering: shared vertices once)."""
    for a, b in zip(slabs, slabs[1:]):
        if a.shared_after != b.shared_before:
            raise InputError(f"{a.path} shares {a.shared_after} vertices with the next slab, "
                             f"{b.path} {b.shared_before} with the previous one")
    offsets, at = [], 0
    for slab in slabs:
        offsets.append(at)
        at += slab.vertices - slab.shared_after
    return offsets


def vertex_blocks(slab: SlabFile, block: int = BLOCK):
    """(first local index, (n, 4) float32 x y z value) blocks of the slab's vertices."""
    with open(slab.path, "rb") as fh:
        fh.seek(slab.data_start)
        for first in range(0, slab.vertices, block):
            n = min(block, slab.vertices - first)
            data = np.fromfile(fh, dtype=VERTEX_DTYPE, count=4 * n)
            if len(data) != 4 * n:
                raise InputError(f"{slab.path}: ends inside its vertices")
            yield first, data.reshape(n, 4)


def face_blocks(slab: SlabFile, block: int = BLOCK):
    """(k, 3) int64 local-index triangles of the slab, at most ``block`` polygons at a time;
    larger polygons are fanned from their first corner. The patched solver writes triangles
    only (scripts/patch_poissonrecon.py), read ``block`` at a time; a file with polygons of
    mixed sizes is read a run of same-size polygons at a time, each read at most twice the
    last run's length (so short runs cost short reads, not a block each)."""
    count = np.dtype(slab.count_dtype)
    index = np.dtype(slab.index_dtype)
    size = os.path.getsize(slab.path)
    with open(slab.path, "rb") as fh:
        fh.seek(slab.faces_start)
        left, window = slab.faces, block
        while left:
            start = fh.tell()
            head = np.fromfile(fh, dtype=count, count=1)
            corners = int(head[0]) if len(head) else 0
            if not 3 <= corners <= max(3, slab.vertices):
                raise InputError(f"{slab.path}: a polygon with {corners} corners, or the faces "
                                 f"cut short")
            fh.seek(start)
            record = np.dtype([("n", count), ("v", index, (corners,))])
            rows = np.fromfile(fh, dtype=record,
                               count=min(window, left, (size - start) // record.itemsize))
            if len(rows) == 0:
                raise InputError(f"{slab.path}: ends inside its faces")
            run = np.flatnonzero(rows["n"] != corners)
            n = int(run[0]) if len(run) else len(rows)   # this run ends where the size changes
            window = min(block, max(64, 2 * n))  # doubles while the runs are long
            fh.seek(start + n * record.itemsize)
            left -= n
            yield _fanned(rows["v"][:n].astype(np.int64))


def _fanned(polygons: np.ndarray) -> np.ndarray:
    """(n, k) polygons as (n * (k - 2), 3) triangles fanned from each one's first corner, the
    triangles of one polygon next to each other."""
    n, k = polygons.shape
    if k == 3:
        return polygons
    fan = np.empty((n, k - 2, 3), dtype=polygons.dtype)
    fan[:, :, 0] = polygons[:, :1]
    fan[:, :, 1] = polygons[:, 1:-1]
    fan[:, :, 2] = polygons[:, 2:]
    return fan.reshape(-1, 3)


@dataclass
class SlabCut:
    """What one box keeps of the slabs: the global ids of its vertices (sorted), their x, y, z
    and densities (float32, relative to the cube's corner), and its triangles in global ids."""

    ids: np.ndarray
    vertices: np.ndarray
    densities: np.ndarray
    triangles: np.ndarray


def cut_slabs(slabs: list[SlabFile], offsets: list[int], boxes, corner,
              block: int = BLOCK) -> list[SlabCut]:
    """For each box (geometry/grid.Box, absolute x-y), the vertices of ``slabs`` inside it and
    the triangles with all three corners inside it, as the one merged mesh would give them
    (vertices in global-id order, triangles in the slabs' order). ``slabs``: the ones to read,
    with ``offsets`` their first global ids."""
    corner = np.asarray(corner, dtype=np.float64)
    kept = [([], [], [], []) for _ in boxes]   # ids, vertices, densities, triangles per box
    for slab, offset in zip(slabs, offsets):
        local = [[] for _ in boxes]            # this slab's local ids inside each box
        for first, data in vertex_blocks(slab, block):
            x = data[:, 0].astype(np.float64) + corner[0]
            y = data[:, 1].astype(np.float64) + corner[1]
            for k, box in enumerate(boxes):
                inside = np.flatnonzero(box.contains(x, y))
                if len(inside):
                    local[k].append(first + inside)
                    kept[k][0].append(offset + first + inside)
                    kept[k][1].append(data[inside, :3])
                    kept[k][2].append(data[inside, 3])
        # which of this slab's vertices each box holds: a lookup per corner, not a search
        inside = [_members(ids, slab.vertices) if ids else None for ids in local]
        for faces in face_blocks(slab, block):
            if len(faces) and (faces.min() < 0 or faces.max() >= slab.vertices):
                raise InputError(f"{slab.path}: a face refers to a vertex that is not there")
            for k, member in enumerate(inside):
                if member is not None:
                    whole = member[faces].all(axis=1)
                    if whole.any():
                        kept[k][3].append(faces[whole] + offset)
    return [_joined(*parts) for parts in kept]


def _members(ids: list[np.ndarray], count: int) -> np.ndarray:
    """A mask over a slab's ``count`` vertices: True at ``ids``."""
    member = np.zeros(count, dtype=bool)
    for part in ids:
        member[part] = True
    return member


def _joined(ids, vertices, densities, triangles) -> SlabCut:
    """A box's pieces from every slab read, each vertex once (shared vertices come from two
    slabs, alike), in global-id order."""
    if not ids:
        return SlabCut(np.zeros(0, np.int64), np.zeros((0, 3), np.float32),
                       np.zeros(0, np.float32), np.zeros((0, 3), np.int64))
    ids = np.concatenate(ids)
    unique, first = np.unique(ids, return_index=True)
    return SlabCut(unique, np.concatenate(vertices)[first], np.concatenate(densities)[first],
                   np.concatenate(triangles) if triangles else np.zeros((0, 3), np.int64))


def slabs_reaching(ranges, lo: float, hi: float, margin: float) -> list[int]:
    """The slabs whose range along their axis (``ranges``: (start, end) per slab) reaches
    [lo, hi], with ``margin`` to spare (a vertex on a boundary plane belongs to both slabs)."""
    return [i for i, (a, b) in enumerate(ranges) if a - margin <= hi and b + margin >= lo]
