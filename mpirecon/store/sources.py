"""What ingest checks across its input files before it writes a point: that they can be one
store. Files whose coordinate systems differ are refused by ingest (their WKT said here in a
few words: name and units, so that feet beside metres reads as such); files that carry no
coordinate system are refused when they lie so far apart that one is likely in other units
or another system (a tile in feet beside tiles in metres lands 3.28 times as far from the
origin: hundreds of kilometres away in any projected system), which would otherwise give a
store whose extent is nearly all empty and a lattice of useless cells. Pure functions.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import InputError

SCATTERED_SIDES = 100   # the inputs' joint extent at least this many times the largest file's
SCATTERED_COVER = 1e-4  # ... and the files' own extents covering less of it: refused
ANGULAR = {"degree", "radian", "grad", "gon", "arc-second", "arc-minute"}
_NAME = re.compile(r'^\s*\w+\[\s*"([^"]*)"')
_UNIT = re.compile(r'(?:UNIT|LENGTHUNIT)\[\s*"([^"]*)"', re.IGNORECASE)


def crs_words(wkt: str) -> str:
    """A coordinate system's WKT in a few words: its name and the units of its axes (pyproj's
    reading; the WKT's own UNIT names, angular ones aside, where pyproj cannot read it)."""
    from .crs import axis_units

    read = axis_units(wkt)
    if read is not None:
        name, units = read
        return f"{name} ({', '.join(units)})" if units else name
    match = _NAME.match(wkt)
    name = match.group(1) if match else " ".join(wkt.split())[:60]
    units = []
    for unit in _UNIT.findall(wkt):
        if unit.lower() not in ANGULAR and unit not in units:
            units.append(unit)
    return f"{name} ({', '.join(units)})" if units else name


def refuse_scattered(stats: list[dict]) -> None:
    """InputError when files (ingest's per-file statistics: path, lo, hi) lie so far apart
    that their joint x-y extent is SCATTERED_SIDES times the largest file's and their own
    extents cover less than SCATTERED_COVER of it."""
    if len(stats) < 2:
        return
    lo = np.array([s["lo"][:2] for s in stats], dtype=np.float64)
    hi = np.array([s["hi"][:2] for s in stats], dtype=np.float64)
    sides = hi - lo
    largest = max(float(sides.max()), 1e-9)
    joint = hi.max(axis=0) - lo.min(axis=0)
    if joint.max() <= SCATTERED_SIDES * largest:
        return
    floor = largest / 1000  # a file of one scan line still has an area
    cover = float(np.prod(np.maximum(sides, floor), axis=1).sum()
                  / np.prod(np.maximum(joint, floor)))
    if cover >= SCATTERED_COVER:
        return
    centres = (lo + hi) / 2
    middle = np.median(centres, axis=0)
    far = int(np.argmax(np.linalg.norm(centres - middle, axis=1)))
    others = np.delete(centres, far, axis=0)
    gap = float(np.linalg.norm(others - centres[far], axis=1).min())
    raise InputError(
        f"the inputs lie far apart: {stats[far]['path']} is {gap:.4g} units from the nearest "
        f"other file, and the {len(stats)} files cover {cover:.2g} of their joint extent "
        f"({joint[0]:.4g} x {joint[1]:.4g}). Is one in other units (feet beside metres) or "
        "another coordinate system, with none recorded in the files? Convert it, or ingest "
        "the groups as separate stores (--allow-scattered ingests them together)")
