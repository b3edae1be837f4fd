"""The HDF5 point store: layout, ingest, and reading the points inside a box.

Layout (``format_version`` 1, documented in docs/store.md):

    /points/xyz             (N, 3) float64   coordinates, cell-sorted
    /points/rgb             (N, 3) uint16    optional, as stored in the input
    /points/normal          (N, 3) float32   optional
    /points/intensity       (N,)   uint16    optional
    /points/classification  (N,)   uint8     optional
    /points/return_number   (N,)   uint8     optional
    /points/number_of_returns (N,) uint8     optional (the pulse's returns: --returns)
    /index/cell_offsets     (NCX*NCY + 1,) int64   points of cell c are [off[c], off[c+1])
    root attributes: format_version, point_count, bbox [xmin ymin zmin xmax ymax zmax],
                     cell_origin [x0 y0], cell_size, cell_shape [NCX NCY], crs,
                     sources (JSON: each input's path, size, mtime_ns, points, crs),
                     vertical_datum (the heights': "EPSG:N", a WKT, "ellipsoidal" or ""),
                     rgb_max, ingest_options (JSON: the options that shaped the store),
                     surface_z [zlo zhi]   the z range of its surfaces: points beyond it are
                                           isolated (birds, multipath; zrange.py)
                     z_outliers [below above]   how many points lie beyond it
                     (both absent in stores made before mpirecon found them: runs then use
                     the whole z range)

Cells are numbered row-major, c = iy * NCX + ix, so the cells of one grid row under a box are one
contiguous range of points: reading a box is one hyperslab per cell row it touches.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, StoreError
from ..geometry.grid import Box

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
ATTRIBUTE_DTYPES = {"rgb": np.uint16, "normal": np.float32, "intensity": np.uint16,
                    "classification": np.uint8, "return_number": np.uint8,
                    "number_of_returns": np.uint8}
DEFAULT_CELLS_ACROSS = 512


@dataclass(frozen=True)
class StoreMeta:
    """What a store's attributes say; small enough to broadcast."""

    path: str
    point_count: int
    bbox: tuple[float, ...]           # xmin ymin zmin xmax ymax zmax
    cell_origin: tuple[float, float]
    cell_size: float
    cell_shape: tuple[int, int]       # NCX, NCY
    crs: str
    attributes: tuple[str, ...]       # optional datasets present under /points
    sources: tuple
    rgb_max: int = 0                  # largest RGB value: 0 means blank colour fields
    surface_z: tuple[float, float] | None = None  # z range of the surfaces (None: not found)
    z_outliers: tuple[int, int] = (0, 0)  # isolated points below and above surface_z
    epsg: int | None = None           # crs's EPSG code, found at ingest (0: it has none);
    #                                   None: a store from before ingest recorded it
    ingest_options: str = ""          # ingest's options as JSON (store/reuse.py compares them)
    # the heights' vertical datum (store/crs.vertical_datum_of: "EPSG:5720", a WKT, or
    # "ellipsoidal"); "": unsaid, by the inputs and at ingest (output/heights.py warns)
    vertical_datum: str = ""

    @property
    def bbox_xy(self) -> tuple[float, float, float, float]:
        return (self.bbox[0], self.bbox[1], self.bbox[3], self.bbox[4])

    @property
    def has_classes(self) -> bool:
        """Whether the points carry their LiDAR class (meshes then do: surface/classes.py)."""
        return "classification" in self.attributes

    @property
    def has_colours(self) -> bool:
        """Whether meshes get colours: the store has RGB, and not only zeros (LiDAR tiles
        often carry blank RGB fields)."""
        return self.rgb_max > 0 and "rgb" in self.attributes


# ---- cell arithmetic (pure) --------------------------------------------------------------------

def cell_of(x: np.ndarray, y: np.ndarray, origin, cell_size: float, shape) -> np.ndarray:
    """Row-major cell number of each point. floor() is monotonic in x, so a point inside a box
    always falls in a cell between the cells of the box's corners: reads by cell are exact."""
    ncx, ncy = shape
    ix = np.clip(np.floor((x - origin[0]) / cell_size), 0, ncx - 1).astype(np.int64)
    iy = np.clip(np.floor((y - origin[1]) / cell_size), 0, ncy - 1).astype(np.int64)
    return iy * ncx + ix


def choose_cell_grid(bbox: np.ndarray, cell_size: float | None = None):
    """Origin, cell size and shape of the store's cell grid over the x-y bounding box."""
    xmin, ymin, _, xmax, ymax, _ = bbox
    extent = max(xmax - xmin, ymax - ymin)
    if cell_size is None:
        cell_size = extent / DEFAULT_CELLS_ACROSS if extent > 0 else 1.0
    if not (cell_size > 0 and np.isfinite(cell_size)):
        raise InputError(f"cell size must be positive, got {cell_size}")
    ncx = max(1, int(np.ceil((xmax - xmin) / cell_size)))
    ncy = max(1, int(np.ceil((ymax - ymin) / cell_size)))
    return (float(xmin), float(ymin)), float(cell_size), (ncx, ncy)


def cell_block(box: Box, meta: StoreMeta) -> tuple[int, int, int, int] | None:
    """The store cells under the box, as inclusive column and row ranges (ix0, ix1, iy0, iy1),
    or None when the box lies outside the cell grid."""
    ncx, ncy = meta.cell_shape
    (x0, y0), cs = meta.cell_origin, meta.cell_size
    if box.xmax < x0 or box.ymax < y0 or box.xmin > x0 + ncx * cs or box.ymin > y0 + ncy * cs:
        return None

    def index(v, o, n):
        return int(np.clip(np.floor((v - o) / cs), 0, n - 1))
    return (index(box.xmin, x0, ncx), index(box.xmax, x0, ncx),
            index(box.ymin, y0, ncy), index(box.ymax, y0, ncy))


def run_cell_counts(meta: StoreMeta, offsets: np.ndarray) -> np.ndarray:
    """The points per store cell (rows along y), those of cells whose centre lies outside the
    run's extent (meta.bbox_xy, narrowed by --bbox) counted as none."""
    ncx, ncy = meta.cell_shape
    counts = np.diff(offsets).reshape(ncy, ncx)
    (x0, y0), cs = meta.cell_origin, meta.cell_size
    xmin, ymin, xmax, ymax = meta.bbox_xy
    cx = x0 + cs * (np.arange(ncx) + 0.5)
    cy = y0 + cs * (np.arange(ncy) + 0.5)
    inside = np.outer((cy >= ymin - cs / 2) & (cy <= ymax + cs / 2),
                      (cx >= xmin - cs / 2) & (cx <= xmax + cs / 2))
    return np.where(inside, counts, 0)


def row_ranges(box: Box, meta: StoreMeta, offsets: np.ndarray) -> list[tuple[int, int]]:
    """Point index ranges [start, stop) that cover every cell under the box; adjacent ranges are
    merged, so a box as wide as the store is a single range."""
    block = cell_block(box, meta)
    if block is None:
        return []
    ix0, ix1, iy0, iy1 = block
    ncx = meta.cell_shape[0]
    ranges: list[tuple[int, int]] = []
    for iy in range(iy0, iy1 + 1):
        start, stop = int(offsets[iy * ncx + ix0]), int(offsets[iy * ncx + ix1 + 1])
        if stop <= start:
            continue
        if ranges and ranges[-1][1] == start:
            ranges[-1] = (ranges[-1][0], stop)
        else:
            ranges.append((start, stop))
    return ranges


# ---- ingest ------------------------------------------------------------------------------------


# ---- reading -----------------------------------------------------------------------------------

REQUIRED_ATTRS = ("format_version", "point_count", "bbox", "cell_origin", "cell_size",
                  "cell_shape")


def read_meta(path: str) -> StoreMeta:
    """Open the store on its own (no MPI), check its layout and return its attributes.

    Every failure raises StoreError naming the file and what is wrong with it.
    """
    import h5py

    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    from .inputs import SUPPORTED_SUFFIXES  # what ingest reads, handed here by mistake

    if path.lower().endswith(SUPPORTED_SUFFIXES):
        raise InputError(f"{path}: a point cloud file, not a point store: make one with "
                         f"'mpirecon ingest {path} -o STORE.h5' first, then give STORE.h5")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise StoreError(f"{path}: not a readable HDF5 file ({exc})") from exc
    with f:
        missing = [a for a in REQUIRED_ATTRS if a not in f.attrs]
        if missing:
            raise StoreError(f"{path}: not an mpirecon point store (missing attributes "
                             f"{', '.join(missing)})")
        version = int(f.attrs["format_version"])
        if version != FORMAT_VERSION:
            raise StoreError(f"{path}: store format version {version} is not supported "
                             f"(this mpirecon reads version {FORMAT_VERSION})")
        if "points/xyz" not in f:
            raise StoreError(f"{path}: store has no /points/xyz dataset")
        if "index/cell_offsets" not in f:
            raise StoreError(f"{path}: store has no cell index (/index/cell_offsets); "
                             f"re-create it with 'mpirecon ingest'")
        count = int(f.attrs["point_count"])
        xyz = f["points/xyz"]
        if xyz.shape != (count, 3) or xyz.dtype != np.float64:
            raise StoreError(f"{path}: /points/xyz has shape {xyz.shape} and dtype {xyz.dtype}, "
                             f"expected ({count}, 3) float64")
        shape = tuple(int(v) for v in f.attrs["cell_shape"])
        offsets = f["index/cell_offsets"]
        if offsets.shape != (shape[0] * shape[1] + 1,):
            raise StoreError(f"{path}: cell index has {offsets.shape} entries, expected "
                             f"{shape[0] * shape[1] + 1}")
        attributes = []
        for name, dtype in ATTRIBUTE_DTYPES.items():
            if f"points/{name}" in f:
                ds = f[f"points/{name}"]
                if ds.shape[0] != count or ds.dtype != dtype:
                    raise StoreError(f"{path}: /points/{name} has shape {ds.shape} and dtype "
                                     f"{ds.dtype}, expected {count} rows of {np.dtype(dtype)}")
                attributes.append(name)
        if count == 0:
            raise StoreError(f"{path}: store holds no points")
        crs = f.attrs.get("crs", "")
        crs = crs.decode() if isinstance(crs, bytes) else str(crs)
        sources = tuple(json.loads(f.attrs.get("sources", "[]")))
        return StoreMeta(path=path, point_count=count,
                         bbox=tuple(float(v) for v in f.attrs["bbox"]),
                         cell_origin=tuple(float(v) for v in f.attrs["cell_origin"]),
                         cell_size=float(f.attrs["cell_size"]), cell_shape=shape, crs=crs,
                         attributes=tuple(attributes), sources=sources,
                         rgb_max=int(f.attrs.get("rgb_max", 0)),
                         surface_z=(tuple(float(v) for v in f.attrs["surface_z"])
                                    if "surface_z" in f.attrs else None),
                         z_outliers=tuple(int(v) for v in f.attrs.get("z_outliers", (0, 0))),
                         epsg=int(f.attrs["crs_epsg"]) if "crs_epsg" in f.attrs else None,
                         ingest_options=_text(f.attrs.get("ingest_options", "")),
                         vertical_datum=_text(f.attrs.get("vertical_datum", "")))


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def mpio_available() -> bool:
    """Whether h5py was built against parallel HDF5 (driver="mpio")."""
    import h5py

    return bool(h5py.get_config().mpi)


def read_cell_offsets(meta: StoreMeta) -> np.ndarray:
    """The cell index alone, read without MPI (rank 0 plans with it before any point is read)."""
    import h5py

    with h5py.File(meta.path, "r") as f:
        offsets = f["index/cell_offsets"][...]
    if offsets[0] != 0 or offsets[-1] != meta.point_count or np.any(np.diff(offsets) < 0):
        raise StoreError(f"{meta.path}: the cell index is corrupt (its offsets must rise from "
                         f"0 to the {meta.point_count} points); re-create the store with "
                         "'mpirecon ingest'")
    return offsets


