"""Filters applied to the points as each chunk reads them: the z range of the store's
surfaces (the isolated points beyond it left out: zrange.py), by classification, decimation to a
minimum spacing for quick previews, and the merging of duplicates. (The x-y box filter narrows
the run's extent instead: pipeline.)

Decimation keeps, in every voxel of a grid anchored at the store's minimum corner, the first
point in store order. Two chunks reading the same overlap keep the same points, so decimation
does not open seams; kept points are input points, with their attributes.

Duplicates: real surveys carry exact copies of points and points a coordinate step from
another (overlapping flight strips, re-projected tiles). They add nothing to the surface, but
they weigh twice in the normals and in Poisson's solve, which refines its octree where they
are: 50% of near-duplicates gave 20% more surface area on a synthetic survey (docs/
reliability.md). A point within the duplicate tolerance (3-D) of a point that comes before it
in coordinate order (x, then y, then z) is left out before the normals: which points stay
depends on the points alone, not on their order in the files; the report counts them per
chunk.
"""

from __future__ import annotations

import numpy as np

from ..config import PointFilter
from ..errors import InputError
from ..geometry.spacing import DUPLICATE_SPACINGS, near_duplicates
from .inputs import PointCloud


def read_chunk(reader, chunk, flt: PointFilter, anchor) -> PointCloud:
    """A chunk's points: its padded box read from the store, the filters applied."""
    return apply_filters(reader.read_box(chunk.padded), flt, anchor)


def apply_filters(cloud: PointCloud, flt: PointFilter, anchor) -> PointCloud:
    keep = np.ones(len(cloud), dtype=bool)
    if flt.z_range is not None:  # the points isolated beyond the surfaces (zrange.py)
        z = cloud.xyz[:, 2]
        keep &= (z >= flt.z_range[0]) & (z <= flt.z_range[1])
    if flt.keep_classes is not None or flt.drop_classes is not None:
        if cloud.classification is None:
            raise InputError("--keep-classes/--drop-classes: the store has no classification")
        if flt.keep_classes is not None:
            keep &= np.isin(cloud.classification, flt.keep_classes)
        if flt.drop_classes is not None:
            keep &= ~np.isin(cloud.classification, flt.drop_classes)
    if flt.returns is not None:
        keep &= returns_mask(cloud, flt.returns)
    if flt.voxel is not None and keep.any():
        rows = np.flatnonzero(keep)
        keys = np.floor((cloud.xyz[rows] - np.asarray(anchor)) / flt.voxel).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        keep = np.zeros(len(cloud), dtype=bool)
        keep[rows[np.sort(first)]] = True
    if keep.all():
        return cloud
    kept = {name: arr[keep] for name, arr in cloud.attributes().items()}
    return PointCloud(xyz=cloud.xyz[keep], crs=cloud.crs, **kept)


def returns_mask(cloud: PointCloud, returns) -> np.ndarray:
    """Which points are one of ``returns`` of their pulse: "first" and "last" of several,
    "intermediate" (neither), "only" (a pulse of one return), as PDAL's filters.returns."""
    if cloud.return_number is None or cloud.number_of_returns is None:
        raise InputError("--returns: the store has no return numbers and numbers of returns "
                         "(LAS inputs carry them; a store made before mpirecon kept the number "
                         "of returns needs 'mpirecon ingest' again)")
    number = cloud.return_number.astype(np.int64)
    of = cloud.number_of_returns.astype(np.int64)
    kinds = {"first": (number == 1) & (of > 1), "last": (number == of) & (of > 1),
             "intermediate": (number > 1) & (number < of), "only": of == 1}
    keep = np.zeros(len(cloud), dtype=bool)
    for kind in returns:
        keep |= kinds[kind]
    return keep


def without_z_outliers(meta, flt: PointFilter):
    """The run's store metadata and filter with the points ingest found isolated beyond the
    store's surfaces left out (zrange.py): the z extent narrowed to them, so that the lattice
    spans the surfaces alone. Unchanged with --keep-z-outliers, or where the store has none
    (or was made before they were found)."""
    import dataclasses

    if flt.keep_z_outliers or meta.surface_z is None or not any(meta.z_outliers):
        return meta, flt
    lo, hi = meta.surface_z
    b = meta.bbox
    return (dataclasses.replace(meta, bbox=(b[0], b[1], lo, b[3], b[4], hi)),
            dataclasses.replace(flt, z_range=(lo, hi)))


def duplicate_tolerance(flt: PointFilter, spacing_xy: float) -> float:
    """--duplicate-tolerance, or DUPLICATE_SPACINGS x the store's x-y point spacing (robust to
    the duplicates themselves); 0 keeps every point."""
    if flt.duplicate_tolerance is not None:
        return flt.duplicate_tolerance
    return DUPLICATE_SPACINGS * spacing_xy


def merge_duplicates(cloud: PointCloud, tolerance: float) -> tuple[PointCloud, np.ndarray]:
    """The cloud without every point that lies within ``tolerance`` (3-D) of a kept point
    before it in coordinate order, and which points were left out (a mask over the cloud).
    Kept points are input points, with their attributes, in their order."""
    drop = near_duplicates(cloud.xyz, tolerance)
    if not drop.any():
        return cloud, drop
    keep = ~drop
    kept = {name: arr[keep] for name, arr in cloud.attributes().items()}
    return PointCloud(xyz=cloud.xyz[keep], crs=cloud.crs, **kept), drop


def clip_extent(bbox_xy, flt: PointFilter):
    """The run's x-y extent: the store's, narrowed to --bbox."""
    if flt.bbox is None:
        return tuple(bbox_xy)
    x0, y0 = max(bbox_xy[0], flt.bbox[0]), max(bbox_xy[1], flt.bbox[1])
    x1, y1 = min(bbox_xy[2], flt.bbox[2]), min(bbox_xy[3], flt.bbox[3])
    if not (x0 < x1 and y0 < y1):
        raise InputError(f"--bbox {list(flt.bbox)} does not overlap the store's extent "
                         f"{[round(v, 3) for v in bbox_xy]}")
    return (x0, y0, x1, y1)
