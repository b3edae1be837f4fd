"""Reading the points of a box from the store (parallel HDF5 when h5py has MPI), and the
store's point spacing from a few patches of it."""

from __future__ import annotations

import numpy as np

from ..geometry.grid import Box
from ..parallel import stopping
from .format import ATTRIBUTE_DTYPES, StoreMeta, mpio_available, read_cell_offsets, row_ranges
from .inputs import PointCloud


class StoreReader:
    """Reads boxes of points from an open store. ``comm`` opens it with the MPI-IO driver
    (a collective open and close); without a communicator, or when h5py has no MPI, each
    process opens the file read-only on its own."""

    def __init__(self, meta: StoreMeta, comm=None):
        import h5py

        self.meta = meta
        self.bytes_read = 0
        self.parallel = comm is not None and mpio_available()
        if self.parallel:
            self._file = h5py.File(meta.path, "r", driver="mpio", comm=comm)
        else:
            self._file = h5py.File(meta.path, "r")
        self._offsets = self._file["index/cell_offsets"][...]
        self.bytes_read += self._offsets.nbytes
        # looked up once: with MPI-IO a lookup by name costs more than a cell row's read (a
        # chunk's read is hundreds of rows: 1.2 s for the example's four chunks, 0.2 s so)
        self._columns = {name: self._file[f"points/{name}"]
                         for name in ("xyz",) + meta.attributes}

    def close(self) -> None:
        """Collective where the file is open with MPI-IO; when this rank was told to stop,
        left to the process's end (the other ranks may be gone)."""
        if stopping.requested() is None:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def read_box(self, box: Box) -> PointCloud:
        """Exactly the points inside the box (``Box.contains``), reading only its cells."""
        ranges = row_ranges(box, self.meta, self._offsets)
        parts: dict[str, list[np.ndarray]] = {n: [] for n in self._columns}
        for start, stop in ranges:
            xyz = self._columns["xyz"][start:stop]
            mask = box.contains(xyz[:, 0], xyz[:, 1])
            parts["xyz"].append(xyz[mask])
            self.bytes_read += xyz.nbytes
            for name in self.meta.attributes:
                arr = self._columns[name][start:stop]
                self.bytes_read += arr.nbytes
                parts[name].append(arr[mask])
        def joined(name, dtype, width):
            if parts[name]:
                return np.concatenate(parts[name])
            return np.zeros((0, width) if width else (0,), dtype=dtype)
        cloud = PointCloud(xyz=joined("xyz", np.float64, 3), crs=self.meta.crs)
        for name in self.meta.attributes:
            width = 3 if name in ("rgb", "normal") else 0
            setattr(cloud, name, joined(name, ATTRIBUTE_DTYPES[name], width))
        return cloud


def sample_spacing(meta: StoreMeta, dims: int = 2) -> float:
    """The store's point spacing (x-y with ``dims`` 2, 3-D with 3), robust to duplicates and
    to uneven density (spacing.py): measured on square patches of cells centred on occupied
    cells spread evenly over the occupied area, a few hundred kilobytes read, the same figure
    whichever rank or grid asks."""
    import h5py

    from ..geometry.spacing import patch_blocks, spacing_of_patches

    offsets = read_cell_offsets(meta)
    ncx, ncy = meta.cell_shape
    blocks = patch_blocks(np.diff(offsets).reshape(ncy, ncx))
    with h5py.File(meta.path, "r") as f:
        xyz = f["points/xyz"]

        def patch(block):
            x0, x1, y0, y1 = block
            return np.concatenate([xyz[offsets[y * ncx + x0]:offsets[y * ncx + x1]]
                                   for y in range(y0, y1)])

        return spacing_of_patches((patch(b) for b in blocks), dims)
