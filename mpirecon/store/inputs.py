"""Reading point clouds from LAS/LAZ, PLY, XYZ (text) and NPY files into plain numpy arrays.

Every reader returns a ``PointCloud``: float64 coordinates and, where the file has them, RGB
(uint16, as stored), normals (float32), intensity and classification. Readers never touch MPI.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

SUPPORTED_SUFFIXES = (".las", ".laz", ".ply", ".xyz", ".txt", ".npy")


def expand_inputs(paths: list[str]) -> list[str]:
    """The input paths with each directory replaced by the point files under it (any depth,
    the SUPPORTED_SUFFIXES only, in sorted order, so that every rank lists the same files in
    the same order); a directory without one is an InputError."""
    files = []
    for path in paths:
        if not os.path.isdir(path):
            files.append(path)
            continue
        found = sorted(os.path.join(root, name) for root, _, names in os.walk(path)
                       for name in names if name.lower().endswith(SUPPORTED_SUFFIXES))
        if not found:
            raise InputError(f"{path}: a directory without point files "
                             f"({', '.join(SUPPORTED_SUFFIXES)})")
        files.extend(found)
    return files


@dataclass
class PointCloud:
    xyz: np.ndarray                       # (N, 3) float64
    rgb: np.ndarray | None = None         # (N, 3) uint16
    normal: np.ndarray | None = None      # (N, 3) float32
    intensity: np.ndarray | None = None   # (N,) uint16
    classification: np.ndarray | None = None  # (N,) uint8
    return_number: np.ndarray | None = None   # (N,) uint8
    number_of_returns: np.ndarray | None = None  # (N,) uint8: of the pulse the point is from
    crs: str = ""                         # WKT when the file says
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.xyz)

    def attributes(self) -> dict[str, np.ndarray]:
        """The optional per-point arrays this cloud carries, by store dataset name."""
        names = ("rgb", "normal", "intensity", "classification", "return_number",
                 "number_of_returns")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


def read_points(path: str) -> PointCloud:
    """Read one file by its suffix; raise InputError naming the file on any problem."""
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise InputError(f"{path}: not a regular file")
    suffix = os.path.splitext(path)[1].lower()
    readers = {".las": _read_las, ".laz": _read_las, ".ply": _read_ply_points,
               ".xyz": _read_xyz, ".txt": _read_xyz, ".npy": _read_npy}
    if suffix not in readers:
        raise InputError(f"{path}: unsupported format {suffix or '(no suffix)'!r}; "
                         f"supported: {', '.join(SUPPORTED_SUFFIXES)}")
    try:
        cloud = readers[suffix](path)
    except InputError:
        raise
    except Exception as exc:  # laspy, numpy and lazrs raise many kinds; name the file
        raise InputError(f"{path}: cannot read as {suffix[1:].upper()}: {exc}") from exc
    if cloud.xyz.ndim != 2 or cloud.xyz.shape[1] != 3:
        raise InputError(f"{path}: coordinates have shape {cloud.xyz.shape}, expected (N, 3)")
    return cloud


# ---- LAS / LAZ ---------------------------------------------------------------------------------

_decoder_threads: int | None = None  # LAZ decoding threads of this process (None: laspy's)


def set_decoder_threads(threads: int | None) -> None:
    """Decode LAZ with ``threads`` threads: one, lazrs's serial decoder (no thread pool); more,
    its parallel decoder on a pool of that size (RAYON_NUM_THREADS, which the pool reads when
    it starts: before the first LAZ file; a value the user set wins). None: laspy's choice,
    which is a pool of every core of the node in every rank."""
    global _decoder_threads
    _decoder_threads = threads
    if threads is not None and threads > 1:
        os.environ.setdefault("RAYON_NUM_THREADS", str(threads))


def _laz_backend():
    import laspy

    if _decoder_threads is None:
        return None
    return laspy.LazBackend.Lazrs if _decoder_threads <= 1 else laspy.LazBackend.LazrsParallel


def _read_las(path: str) -> PointCloud:
    import laspy

    with laspy.open(path, laz_backend=_laz_backend()) as reader:
        return _las_cloud(reader.read(), las_crs(reader.header))


def las_crs(header) -> str:
    """WKT of the file's coordinate system, or ""."""
    try:
        parsed = header.parse_crs()
        if parsed is not None:
            return parsed.to_wkt()
    except Exception:  # pyproj missing or an unparsable VLR: fall back to the raw WKT VLR
        for vlr in header.vlrs:
            if getattr(vlr, "record_id", None) == 2112:  # OGC coordinate system WKT
                raw = getattr(vlr, "string", None) or getattr(vlr, "record_data", b"")
                crs = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)
                return crs.rstrip("\x00")
    return ""


def _las_cloud(las, crs: str) -> PointCloud:
    """A LAS record (whole file or one batch) as a PointCloud."""
    # scaled coordinates: laspy applies scale and offset in float64
    xyz = np.column_stack([np.asarray(las.x, dtype=np.float64),
                           np.asarray(las.y, dtype=np.float64),
                           np.asarray(las.z, dtype=np.float64)])
    dims = set(las.point_format.dimension_names)
    rgb = None
    if {"red", "green", "blue"} <= dims:
        rgb = np.column_stack([np.asarray(las.red), np.asarray(las.green),
                               np.asarray(las.blue)]).astype(np.uint16)

    def field(name, dtype):
        return np.asarray(las[name], dtype=dtype) if name in dims else None

    return PointCloud(xyz=xyz, rgb=rgb, intensity=field("intensity", np.uint16),
                      classification=field("classification", np.uint8),
                      return_number=field("return_number", np.uint8),
                      number_of_returns=field("number_of_returns", np.uint8), crs=crs)


def iter_batches(path: str, batch: int):
    """The file's points in batches of at most ``batch`` (LAS/LAZ: streamed with laspy's
    chunked reader, so memory is bounded by the batch; other formats are read whole, then
    sliced). Errors name the file, as read_points does."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in (".las", ".laz"):
        cloud = read_points(path)
        for start in range(0, max(len(cloud), 1), batch):
            yield _slice(cloud, start, start + batch)
        return
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file" if not os.path.exists(path)
                         else f"{path}: not a regular file")
    import laspy

    try:
        with laspy.open(path, laz_backend=_laz_backend()) as reader:
            crs = las_crs(reader.header)
            if reader.header.point_count == 0:
                yield PointCloud(xyz=np.zeros((0, 3)), crs=crs)
                return
            for record in reader.chunk_iterator(batch):
                yield _las_cloud(record, crs)
    except InputError:
        raise
    except Exception as exc:  # a truncated or corrupt file fails here, possibly mid-way
        raise InputError(f"{path}: cannot read as {suffix[1:].upper()}: {exc}") from exc


def _slice(cloud: PointCloud, start: int, stop: int) -> PointCloud:
    kept = {name: arr[start:stop] for name, arr in cloud.attributes().items()}
    return PointCloud(xyz=cloud.xyz[start:stop], crs=cloud.crs, **kept)


# ---- PLY ---------------------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "int64": "i8", "longlong": "i8", "uint64": "u8", "ulonglong": "u8",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list  # (name, dtype) or (name, ("list", count_dtype, item_dtype))


def read_ply(path: str) -> dict[str, np.ndarray]:
    """A small PLY reader: every element as a structured array (vertex) or, for a face list,
    an (M, 3) int64 array under 'face'. Supports ascii and binary of either byte order."""
    with open(path, "rb") as fh:
        magic = fh.readline().strip()
        if magic != b"ply":
            raise InputError(f"{path}: not a PLY file (no 'ply' magic line)")
        fmt, elements = None, []
        while True:
            line = fh.readline()
            if not line:
                raise InputError(f"{path}: PLY header has no end_header")
            words = line.decode("ascii", "replace").split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append(PlyElement(words[1], int(words[2]), []))
            elif words[0] == "property":
                if not elements:
                    raise InputError(f"{path}: PLY property before any element")
                if words[1] == "list":
                    elements[-1].properties.append(
                        (words[4], ("list", _PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
                else:
                    elements[-1].properties.append((words[2], _PLY_TYPES[words[1]]))
            elif words[0] == "end_header":
                break
        if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
            raise InputError(f"{path}: unsupported PLY format {fmt!r}")
        data = fh.read()
    if fmt == "ascii":
        return _parse_ply_ascii(path, data, elements)
    order = "<" if fmt == "binary_little_endian" else ">"
    return _parse_ply_binary(path, data, elements, order)


def _parse_ply_binary(path, data, elements, order):
    out, pos = {}, 0
    for el in elements:
        lists = [p for p in el.properties if isinstance(p[1], tuple)]
        if not lists:
            dtype = np.dtype([(n, order + t) for n, t in el.properties])
            need = dtype.itemsize * el.count
            if pos + need > len(data):
                raise InputError(f"{path}: PLY is truncated in element {el.name!r}")
            out[el.name] = np.frombuffer(data, dtype=dtype, count=el.count, offset=pos)
            pos += need
        elif len(el.properties) == 1:
            _, (_, count_t, item_t) = el.properties[0]
            out[el.name], pos = _parse_binary_list(path, data, pos, el, count_t, item_t, order)
        else:
            raise InputError(f"{path}: PLY element {el.name!r} mixes lists and scalars")
    return out


def _parse_binary_list(path, data, pos, el, count_t, item_t, order):
    """Face lists: the fast path assumes every face is a triangle, and checks that it is."""
    count_size, item_size = np.dtype(count_t).itemsize, np.dtype(item_t).itemsize
    dtype = np.dtype([("n", order + count_t), ("v", order + item_t, 3)])
    need = dtype.itemsize * el.count
    if el.count == 0:
        return np.zeros((0, 3), dtype=np.int64), pos
    if pos + need > len(data):
        raise InputError(f"{path}: PLY is truncated in element {el.name!r}")
    rec = np.frombuffer(data, dtype=dtype, count=el.count, offset=pos)
    if not np.all(rec["n"] == 3):
        raise InputError(f"{path}: PLY faces that are not triangles are not supported "
                         f"(sizes {count_size}/{item_size})")
    return rec["v"].astype(np.int64), pos + need


def _parse_ply_ascii(path, data, elements):
    lines = data.decode("ascii", "replace").splitlines()
    out, pos = {}, 0
    for el in elements:
        rows = lines[pos:pos + el.count]
        if len(rows) < el.count:
            raise InputError(f"{path}: PLY is truncated in element {el.name!r}")
        pos += el.count
        if any(isinstance(p[1], tuple) for p in el.properties):
            faces = [list(map(int, r.split()))[1:] for r in rows]
            if any(len(f) != 3 for f in faces):
                raise InputError(f"{path}: PLY faces that are not triangles are not supported")
            out[el.name] = np.array(faces, dtype=np.int64).reshape(-1, 3)
        else:
            dtype = np.dtype([(n, t) for n, t in el.properties])
            table = np.array([tuple(r.split()) for r in rows], dtype=object) if rows else []
            arr = np.zeros(el.count, dtype=dtype)
            for i, (n, _) in enumerate(el.properties):
                if el.count:
                    arr[n] = np.asarray(table[:, i], dtype=float)
            out[el.name] = arr
    return out


def _read_ply_points(path: str) -> PointCloud:
    elements = read_ply(path)
    vertex = elements.get("vertex")
    if vertex is None or len(vertex) == 0:
        raise InputError(f"{path}: PLY has no vertices")
    names = vertex.dtype.names
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{path}: PLY vertices have no x, y, z")
    xyz = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    rgb = None
    if {"red", "green", "blue"} <= set(names):
        rgb = np.column_stack([vertex["red"], vertex["green"], vertex["blue"]]).astype(np.uint16)
    normal = None
    if {"nx", "ny", "nz"} <= set(names):
        normal = np.column_stack([vertex["nx"], vertex["ny"], vertex["nz"]]).astype(np.float32)
    intensity = (np.asarray(vertex["intensity"]).astype(np.uint16)
                 if "intensity" in names and np.issubdtype(vertex["intensity"].dtype, np.integer)
                 else None)
    return PointCloud(xyz=xyz, rgb=rgb, normal=normal, intensity=intensity)


# ---- XYZ text and NPY --------------------------------------------------------------------------

def _from_columns(path: str, table: np.ndarray) -> PointCloud:
    """Columns: x y z, then optionally r g b (0-255 or 0-65535), then optionally nx ny nz."""
    table = np.atleast_2d(table)
    if table.size == 0:
        return PointCloud(xyz=np.zeros((0, 3)))
    ncol = table.shape[1]
    if ncol not in (3, 6, 9):
        raise InputError(f"{path}: expected 3 (x y z), 6 (+ r g b) or 9 (+ nx ny nz) columns, "
                         f"got {ncol}")
    cloud = PointCloud(xyz=np.ascontiguousarray(table[:, :3], dtype=np.float64))
    if ncol >= 6:
        cloud.rgb = np.clip(np.rint(table[:, 3:6]), 0, 65535).astype(np.uint16)
    if ncol == 9:
        cloud.normal = table[:, 6:9].astype(np.float32)
    return cloud


def _read_xyz(path: str) -> PointCloud:
    import warnings

    with warnings.catch_warnings():  # an empty file is reported by ingest, not as a warning
        warnings.simplefilter("ignore", UserWarning)
        table = np.loadtxt(path, dtype=np.float64, comments="#", ndmin=2)
    return _from_columns(path, table)


def _read_npy(path: str) -> PointCloud:
    arr = np.load(path, allow_pickle=False)
    if arr.dtype.names:
        names = set(arr.dtype.names)
        if not {"x", "y", "z"} <= names:
            raise InputError(f"{path}: structured array has no x, y, z fields")
        cloud = PointCloud(xyz=np.column_stack([arr["x"], arr["y"], arr["z"]]).astype(np.float64))
        if {"red", "green", "blue"} <= names:
            cloud.rgb = np.column_stack([arr["red"], arr["green"], arr["blue"]]).astype(np.uint16)
        if {"nx", "ny", "nz"} <= names:
            cloud.normal = np.column_stack([arr["nx"], arr["ny"], arr["nz"]]).astype(np.float32)
        return cloud
    if arr.ndim != 2:
        raise InputError(f"{path}: expected a 2-D array of columns, got shape {arr.shape}")
    return _from_columns(path, arr.astype(np.float64))
