"""Building the point store from many files on many ranks, in bounded memory.

The input files are split over the ranks in contiguous blocks (rank r takes files
[r*F/n, (r+1)*F/n)), balanced by file size. Each rank streams its files in batches of at most
``batch`` points (laspy's chunked reader for LAS/LAZ; other formats are read whole, then
sliced), three times:

  1. statistics: finite-point bounding box, counts, attributes, CRS, largest RGB value;
     reduced over all ranks, they fix the cell grid and the attributes every file has;
  2. counts per cell; an exclusive scan over the ranks gives each rank, in every cell, the
     first row for its points (after the points of the lower ranks' files);
  3. the points: each batch sorted by cell (stable) and spilled to a temporary file beside the
     output, then gathered back in windows of consecutive cells and written as long runs of
     rows, every rank into the same file through MPI-IO (see _write_points); each window's
     lowest and highest z per cell are kept.

Once the file is closed, and before it gets its name, the ranks read it back around the cells
with the highest and lowest points and find the z range of its surfaces, past which the
points are isolated (birds, multipath: zrange.py); it is written as two attributes.

So within a cell the points keep the input order (file order, then point order), whatever the
number of ranks: 1 and N ranks write identical stores. Peak memory per rank is a few batches
plus two int64 arrays over the cells; it does not grow with the input. Without parallel h5py
(or on one rank) rank 0 does all three passes over all files and the others wait.

Non-finite points are dropped and counted per file. Files in different coordinate systems are
refused unless ``allow_mixed_crs``, and files lying so far apart that one is likely in other
units (sources.py) unless ``allow_scattered``. The store is written under a temporary name
and renamed when complete; any error on any rank removes it and is raised on every rank.
"""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np

from ..atomic import check_directory, temporary_dir
from ..errors import InputError
from ..parallel.collective import first_error, on_root, raise_if_any
from ..parallel.h5files import write_hdf5_atomically
from .crs import epsg_of, given_crs, given_vertical_datum, same_crs, vertical_datum_of
from .format import (
    ATTRIBUTE_DTYPES,
    FORMAT_VERSION,
    StoreMeta,
    cell_of,
    choose_cell_grid,
    mpio_available,
)
from .ingest_progress import PassProgress
from .inputs import PointCloud, expand_inputs, iter_batches, set_decoder_threads
from .reuse import file_identity, options_record
from .sources import crs_words, refuse_scattered
from .zrange import agree, search_extremes, widen_extremes

log = logging.getLogger(__name__)

DEFAULT_BATCH = 1_000_000  # points per batch: about 60 MB of arrays at full attributes


def split_files(inputs: list[str], n: int) -> list[list[int]]:
    """Contiguous blocks of file indices, one per rank, balanced by file size."""
    sizes = np.array([max(os.path.getsize(p), 1) if os.path.isfile(p) else 1 for p in inputs],
                     dtype=np.float64)
    edges = np.concatenate([[0.0], np.cumsum(sizes)])
    bounds = np.searchsorted(edges, np.linspace(0, edges[-1], n + 1)[1:-1], side="left")
    cuts = [0, *[int(b) for b in bounds], len(inputs)]
    return [list(range(cuts[r], max(cuts[r], cuts[r + 1]))) for r in range(n)]


def ingest(inputs: list[str], output: str, cell_size: float | None = None, comm=None,
           batch: int = DEFAULT_BATCH, allow_mixed_crs: bool = False,
           allow_scattered: bool = False, threads: int | None = None,
           crs: str | None = None, vertical_datum: str | None = None) -> StoreMeta:
    """Build the store from the input files. Collective on ``comm`` (None: this process
    alone), which is duplicated so that ingest's messages never meet the caller's. Returns the
    store's metadata on every rank; raises the same InputError on every rank on failure,
    leaving no store behind. ``threads``: LAZ decoding threads per rank (default: the node's
    cores divided among its ranks). ``crs`` ("EPSG:2154", a WKT): the coordinate system of
    inputs that record none (XYZ, NPY, LAS without one); inputs that record another are
    refused. ``vertical_datum`` ("EPSG:5720", "ellipsoidal"): the heights' datum where the
    inputs do not say it (a compound system does); it overrides theirs."""
    from mpi4py import MPI

    from ..parallel.node import ranks_on_this_node, threads_per_rank

    comm = (MPI.COMM_SELF if comm is None else comm).Dup()
    set_decoder_threads(threads_per_rank(threads, ranks_on_this_node(comm)))
    try:
        return _ingest(inputs, output, cell_size, comm, batch, allow_mixed_crs,
                       allow_scattered, given_crs(crs),
                       options_record(cell_size, crs, allow_mixed_crs, allow_scattered),
                       given_vertical_datum(vertical_datum))
    finally:
        comm.Free()


def _ingest(inputs, output, cell_size, comm, batch, allow_mixed_crs,
            allow_scattered, crs="", options="", vertical_datum="") -> StoreMeta:
    from mpi4py import MPI

    # a directory: its point files, listed once (not by every rank on a shared filesystem)
    inputs = on_root(comm, lambda: expand_inputs(inputs))
    if not inputs:
        raise InputError("no input files given")
    if batch < 1:
        raise InputError(f"batch must be at least 1 point, got {batch}")
    parallel = comm.Get_size() > 1 and mpio_available()
    workers = comm.Get_size() if parallel else 1
    rank = comm.Get_rank()
    mine = split_files(inputs, workers)[rank] if rank < workers else []
    active = rank < workers  # without MPI h5py only rank 0 reads and writes

    stats, error = None, None
    try:
        check_directory(output)
        stats = [_file_stats(i, inputs[i], batch) for i in mine] if active else []
    except InputError as exc:
        error = exc
    raise_if_any(comm, error)
    meta, attributes = _agree(comm, inputs, output, stats, cell_size, allow_mixed_crs,
                              allow_scattered, crs)
    meta = dataclasses.replace(meta, ingest_options=options,
                               vertical_datum=vertical_datum or vertical_datum_of(meta.crs))

    counts, error = None, None
    n_cells = meta.cell_shape[0] * meta.cell_shape[1]
    mine_points = sum(s["points"] for s in stats or [])
    try:
        counts = np.zeros(n_cells, dtype=np.int64)
        if active:
            progress = PassProgress(rank, "pass 2 of 3 (counting)", mine_points)
            for i in mine:
                for cloud in _finite_batches(inputs[i], batch):
                    counts += np.bincount(_cells(cloud, meta), minlength=n_cells)
                    progress.add(len(cloud))
            progress.finish()
    except InputError as exc:
        error = exc
    raise_if_any(comm, error)
    total = np.empty_like(counts)
    comm.Allreduce(counts, total, op=MPI.SUM)
    first_row = np.zeros_like(counts)  # this rank's first row in each cell, after lower ranks
    comm.Exscan(counts, first_row, op=MPI.SUM)
    if rank == 0:
        first_row[:] = 0
    offsets = np.concatenate([[0], np.cumsum(total)]).astype(np.int64)
    first_row += offsets[:-1]
    del total

    surface = _write(comm, output, meta, attributes, offsets, first_row, counts, inputs, mine,
                     batch, parallel, active, mine_points)
    return dataclasses.replace(meta, **surface)


def _finite_batches(path: str, batch: int):
    for cloud in iter_batches(path, batch):
        finite = np.isfinite(cloud.xyz).all(axis=1)
        yield cloud if finite.all() else _subset(cloud, finite)


def _subset(cloud: PointCloud, mask: np.ndarray) -> PointCloud:
    kept = {name: arr[mask] for name, arr in cloud.attributes().items()}
    return PointCloud(xyz=cloud.xyz[mask], crs=cloud.crs, **kept)


def _file_stats(index: int, path: str, batch: int) -> dict:
    """Pass 1 over one file (its size and modification time first: what a later run
    compares to reuse the store, store/reuse.py)."""
    _, size, mtime_ns = file_identity(path)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    kept = dropped = rgb_max = 0
    names, crs = None, ""
    for cloud in iter_batches(path, batch):
        crs = cloud.crs or crs
        finite = np.isfinite(cloud.xyz).all(axis=1)
        dropped += int((~finite).sum())
        xyz = cloud.xyz[finite]
        kept += len(xyz)
        if len(xyz):
            lo, hi = np.minimum(lo, xyz.min(axis=0)), np.maximum(hi, xyz.max(axis=0))
        here = set(cloud.attributes())
        names = here if names is None else names & here
        if cloud.rgb is not None and len(cloud.rgb):
            rgb_max = max(rgb_max, int(cloud.rgb[finite].max(initial=0)))
    if dropped:
        log.warning("%s: dropped %d points with NaN or infinite coordinates", path, dropped)
    log.info("read %s: %d points", path, kept)
    return {"index": index, "path": os.path.abspath(path), "size": size,
            "mtime_ns": mtime_ns, "points": kept,
            "dropped_non_finite": dropped, "crs": crs, "lo": lo, "hi": hi,
            "attributes": sorted(names or ()), "rgb_max": rgb_max}


def _agree(comm, inputs, output, stats, cell_size, allow_mixed_crs, allow_scattered,
           crs=""):
    """Every rank's file statistics put together: the store's metadata, the same everywhere."""
    every = sorted((s for part in comm.allgather(stats) for s in part),
                   key=lambda s: s["index"])
    total = sum(s["points"] for s in every)
    if total == 0:
        raise InputError("the inputs hold no points: " + ", ".join(inputs))
    crs_seen: dict = {}  # one key per system, by meaning (two spellings of one are one)
    for s in every:
        if s["crs"]:
            key = next((k for k in crs_seen if same_crs(k, s["crs"])), s["crs"])
            crs_seen.setdefault(key, []).append(s["path"])
    if len(crs_seen) > 1 and not allow_mixed_crs:
        raise InputError("inputs are in different coordinate systems: "
                         + "; ".join((f"{v[0]} and {len(v) - 1} more" if len(v) > 1 else v[0])
                                     + f" in {crs_words(k)}" for k, v in crs_seen.items())
                         + " (--allow-mixed-crs to ingest them anyway)")
    recorded = next(iter(crs_seen), "")
    if crs and recorded and not same_crs(crs, recorded) and not allow_mixed_crs:
        raise InputError(f"--crs says {crs_words(crs)}, but {crs_seen[recorded][0]} records "
                         f"{crs_words(recorded)} (leave --crs out, or --allow-mixed-crs)")
    with_points = [s for s in every if s["points"]]
    if not allow_scattered:
        refuse_scattered(with_points)
    names = set.intersection(*(set(s["attributes"]) for s in with_points))
    dropped = set.union(*(set(s["attributes"]) for s in with_points)) - names
    if dropped and comm.Get_rank() == 0:
        log.warning("attributes not present in every input are dropped: %s",
                    ", ".join(sorted(dropped)))
    lo = np.min([s["lo"] for s in with_points], axis=0)
    hi = np.max([s["hi"] for s in with_points], axis=0)
    bbox = np.concatenate([lo, hi])
    origin, cs, shape = choose_cell_grid(bbox, cell_size)
    attributes = tuple(sorted(names))
    sources = tuple({k: s[k] for k in ("path", "size", "mtime_ns", "points",
                                       "dropped_non_finite", "crs")} for s in every)
    system = recorded or crs
    meta = StoreMeta(path=output, point_count=int(total), bbox=tuple(map(float, bbox)),
                     cell_origin=origin, cell_size=cs, cell_shape=shape,
                     crs=system, attributes=attributes, sources=sources,
                     rgb_max=max(s["rgb_max"] for s in every) if "rgb" in names else 0,
                     # identified once here: PROJ takes 0.2-0.3 s, which every run would pay
                     epsg=(epsg_of(system) or 0) if system else 0)
    return meta, attributes


def _cells(cloud: PointCloud, meta: StoreMeta) -> np.ndarray:
    return cell_of(cloud.xyz[:, 0], cloud.xyz[:, 1], meta.cell_origin, meta.cell_size,
                   meta.cell_shape)


def _write(comm, output, meta, attributes, offsets, first_row, counts, inputs, mine, batch,
           parallel, active, mine_points):
    """Pass 3: every active rank writes its points at their rows, into a file that appears
    only when complete, with its surfaces' z range (returned as StoreMeta fields)."""
    n_cells = len(counts)
    surface = {}
    extremes = [np.full(n_cells, np.inf), np.full(n_cells, -np.inf)]  # this rank's, per cell

    def write(fh):
        if active:
            _write_points(fh, output, inputs, mine, batch, meta, attributes, first_row, counts,
                          extremes, PassProgress(comm.Get_rank(), "pass 3 of 3 (sorting and "
                                                 "writing)", mine_points, steps=2))
        return None

    write_hdf5_atomically(
        comm, output, parallel,
        lambda fh: _create_layout(fh, meta, attributes, offsets,
                                  write_index=comm.Get_rank() == 0),
        write, "store",
        finish=lambda tmp: _surface_z(comm, tmp, output, meta, offsets, *extremes, surface))
    return surface


def _surface_z(comm, tmp, output, meta, offsets, cell_lo, cell_hi, surface: dict):
    """Collective, on the closed store: every rank searches its share of the cells for the
    highest and lowest points that are not isolated (zrange.py); rank 0 writes the range
    found as attributes; ``surface`` gets them as StoreMeta fields. An error message or
    None."""
    import h5py
    from mpi4py import MPI

    comm.Allreduce(MPI.IN_PLACE, cell_lo, op=MPI.MIN)
    comm.Allreduce(MPI.IN_PLACE, cell_hi, op=MPI.MAX)
    found, error = None, None
    try:
        with h5py.File(tmp, "r") as f:
            found = search_extremes(f["points/xyz"], offsets, meta.cell_shape, meta.cell_size,
                                    cell_lo, cell_hi, comm.Get_rank(), comm.Get_size())
    except (OSError, ValueError) as exc:
        error = f"{output}: cannot read the store back to find its z range: {exc}"
    error = first_error(comm, error)
    if error is not None:
        return error
    z = agree(comm, found)  # every rank has closed the file: rank 0 may open it to write
    lo, hi = (z.lo, z.hi) if z is not None else (meta.bbox[2], meta.bbox[5])
    outliers = (z.below, z.above) if z is not None else (0, 0)
    surface.update(surface_z=(lo, hi), z_outliers=outliers)
    if comm.Get_rank() != 0:
        return None
    with h5py.File(tmp, "r+") as f:
        f.attrs["surface_z"] = np.array([lo, hi])
        f.attrs["z_outliers"] = np.array(outliers, dtype=np.int64)
    if any(outliers):
        log.warning("%d points lie isolated below z %.6g and %d above z %.6g (birds, multipath, "
                    "noise; the store's z range is %.6g to %.6g): runs leave them out "
                    "(--keep-z-outliers keeps them)", outliers[0], lo, outliers[1], hi,
                    meta.bbox[2], meta.bbox[5])
    return None


def _create_layout(fh, meta: StoreMeta, attributes, offsets, write_index: bool) -> None:
    import json

    n = meta.point_count
    points = fh.create_group("points")
    points.create_dataset("xyz", (n, 3), dtype="<f8")
    for name in attributes:
        width = (3,) if name in ("rgb", "normal") else ()
        points.create_dataset(name, (n, *width), dtype=ATTRIBUTE_DTYPES[name])
    index = fh.create_group("index").create_dataset("cell_offsets", (len(offsets),),
                                                    dtype="<i8")
    if write_index:  # the same offsets on every rank: one of them writes them
        index[...] = offsets
    fh.attrs["format_version"] = FORMAT_VERSION
    fh.attrs["point_count"] = n
    fh.attrs["bbox"] = np.asarray(meta.bbox)
    fh.attrs["cell_origin"] = np.asarray(meta.cell_origin)
    fh.attrs["cell_size"] = meta.cell_size
    fh.attrs["cell_shape"] = np.asarray(meta.cell_shape, dtype=np.int64)
    fh.attrs["crs"] = meta.crs
    if meta.epsg is not None:
        fh.attrs["crs_epsg"] = meta.epsg
    fh.attrs["sources"] = json.dumps(list(meta.sources))
    fh.attrs["rgb_max"] = meta.rgb_max
    fh.attrs["ingest_options"] = meta.ingest_options
    fh.attrs["vertical_datum"] = meta.vertical_datum


def _write_points(fh, output, inputs, mine, batch, meta, attributes, first_row, counts,
                  extremes, progress):
    """This rank's points into the store, in cell order. Input files are in scan order, so
    a batch holds a few points of many cells: written as it comes, every cell would be a write
    of its own. Instead each batch is sorted by cell and spilled to a temporary file next to
    the output (an external sort: the spill is the size of this rank's share of the store);
    then windows of consecutive cells holding at most ``batch`` of this rank's points are
    gathered from every spilled run (in run order, so input order is kept within a cell) and
    written as a few long runs of rows. ``extremes``: this rank's lowest and highest z per
    cell, lowered and raised here. ``progress`` counts every point twice: spilled, written."""
    import shutil

    spill = temporary_dir("spill", os.path.dirname(os.path.abspath(output)))
    try:
        runs = []
        for i in mine:
            for cloud in _finite_batches(inputs[i], batch):
                runs.append(_spill(spill, len(runs), cloud, _cells(cloud, meta), attributes))
                progress.add(len(cloud))
        ends = np.cumsum(counts)
        c0 = 0
        while c0 < len(counts):
            # the next window: consecutive cells holding at most `batch` of this rank's points
            c1 = int(np.searchsorted(ends, ends[c0 - 1] + batch if c0 else batch, "right"))
            c1 = max(c1, c0 + 1)
            window = _gather_window(runs, c0, c1, attributes)
            if window is not None:
                _write_sorted(fh, window, first_row, attributes)
                widen_extremes(*extremes, window["cells"], window["xyz"][:, 2])
                progress.add(len(window["cells"]))
            c0 = c1
        progress.finish()
    finally:
        shutil.rmtree(spill, ignore_errors=True)


def _spill(directory, k, cloud, cells, attributes) -> dict:
    order = np.argsort(cells, kind="stable")
    paths = {}
    for name, arr in [("cells", cells), ("xyz", cloud.xyz)] + [
            (n, getattr(cloud, n).astype(ATTRIBUTE_DTYPES[n])) for n in attributes]:
        paths[name] = os.path.join(directory, f"run{k:06d}-{name}.npy")
        np.save(paths[name], arr[order])
    return paths


def _gather_window(runs, c0: int, c1: int, attributes):
    """Every spilled run's points in cells [c0, c1), sorted by cell; input order kept."""
    parts = {name: [] for name in ("cells", "xyz", *attributes)}
    for run in runs:
        cells = np.load(run["cells"], mmap_mode="r")
        a, b = np.searchsorted(cells, c0, "left"), np.searchsorted(cells, c1, "left")
        if a == b:
            continue
        for name in parts:
            parts[name].append(np.array(np.load(run[name], mmap_mode="r")[a:b]))
    if not parts["cells"]:
        return None
    window = {name: np.concatenate(arrs) for name, arrs in parts.items()}
    order = np.argsort(window["cells"], kind="stable")  # runs were in input order
    return {name: arr[order] for name, arr in window.items()}


def _write_sorted(fh, window: dict, row: np.ndarray, attributes) -> None:
    """Points sorted by cell, written as runs of consecutive rows. ``row``: this rank's next
    free row in every cell, advanced here. Consecutive cells whose rows follow on (no other
    rank's points between them) are one write."""
    sorted_cells = window["cells"]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    lengths = np.diff(np.r_[starts, len(sorted_cells)])
    unique = sorted_cells[starts]
    dest = row[unique]
    row[unique] += lengths
    joined = np.flatnonzero(np.r_[True, dest[1:] != dest[:-1] + lengths[:-1]])
    run_end = np.r_[starts[joined[1:]], len(sorted_cells)]
    for j, a, b in zip(joined, starts[joined], run_end):
        first = int(dest[j])
        for name in ("xyz", *attributes):
            fh["points"][name][first:first + (b - a)] = window[name][a:b]
