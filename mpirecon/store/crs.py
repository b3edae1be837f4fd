"""Coordinate systems by meaning, with pyproj (PROJ): two spellings of one system (a WKT1 and
a WKT2 of EPSG:2154, an ESRI and an OGC name) are the same system; its EPSG code where it has
one; its WKT in the dialect a sidecar needs. Where pyproj cannot read a text the text itself
is all there is: two texts are then the same system only when they are equal."""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=64)
def _parsed(wkt: str):
    try:
        from pyproj import CRS
        from pyproj.exceptions import CRSError
    except ImportError:  # a dependency: only a broken install lacks it
        return None
    try:
        return CRS.from_user_input(wkt)
    except (CRSError, ValueError, TypeError):
        return None


def given_crs(text: str | None) -> str:
    """A coordinate system given by the user ("EPSG:2154", a WKT, a PROJ string) as WKT; ""
    for None. InputError where PROJ does not know it."""
    from ..errors import InputError

    if not text:
        return ""
    crs = _parsed(text)
    if crs is None:
        raise InputError(f"--crs {text!r}: not a coordinate system PROJ knows (give e.g. "
                         "EPSG:2154, or a WKT)")
    return crs.to_wkt()


def same_crs(a: str, b: str) -> bool:
    """Whether two WKTs name the same coordinate system (axis order aside)."""
    if a == b:
        return True
    ca, cb = _parsed(a), _parsed(b)
    if ca is None or cb is None:
        return False
    return bool(ca.equals(cb, ignore_axis_order=True))


def epsg_of(wkt: str) -> int | None:
    """The EPSG code of the system (PROJ's identification, 70% confidence), or None."""
    crs = _parsed(wkt) if wkt else None
    if crs is None:
        return None
    try:
        return crs.to_epsg(min_confidence=70)
    except Exception:  # identification can fail deep in PROJ on odd systems: then no code
        return None


def store_epsg(meta) -> int | None:
    """The EPSG code of a store's system (format.StoreMeta): the one ingest recorded, else
    (a store written before ingest recorded it) PROJ's identification now."""
    if meta.epsg is not None:
        return meta.epsg or None
    return epsg_of(meta.crs) if meta.crs else None


def axis_units(wkt: str):
    """(name, the distinct units of its axes) of the system, or None where pyproj cannot
    read it."""
    crs = _parsed(wkt) if wkt else None
    if crs is None:
        return None
    units: list[str] = []
    for axis in crs.axis_info:
        if axis.unit_name and axis.unit_name not in units:
            units.append(axis.unit_name)
    return crs.name, units


def esri_wkt(wkt: str) -> str:
    """The system as ESRI WKT (what a ``.prj`` sidecar holds), or the text as it is."""
    crs = _parsed(wkt) if wkt else None
    if crs is None:
        return wkt
    try:
        return crs.to_wkt("WKT1_ESRI")
    except Exception:  # a system ESRI's dialect cannot say (a compound one): keep the WKT
        return crs.to_wkt()


ELLIPSOIDAL = "ellipsoidal"  # --vertical-datum: the heights are already above the ellipsoid


def vertical_datum_of(wkt: str) -> str:
    """The vertical system that a compound system names ("EPSG:N" where PROJ identifies it,
    else its WKT); "" for a system without one (most LAS files: the heights' datum unsaid)."""
    crs = _parsed(wkt) if wkt else None
    if crs is None or not crs.is_compound:
        return ""
    vertical = next((c for c in crs.sub_crs_list if c.is_vertical), None)
    return _spelled(vertical) if vertical is not None else ""


def horizontal_of(wkt: str) -> str:
    """A compound system's horizontal part (WKT), or the system itself."""
    crs = _parsed(wkt) if wkt else None
    if crs is None or not crs.is_compound:
        return wkt
    return next((c for c in crs.sub_crs_list if not c.is_vertical)).to_wkt()


def given_vertical_datum(text: str | None) -> str:
    """--vertical-datum as given: "ellipsoidal", or a vertical system PROJ knows (EPSG:5720,
    a WKT), spelled "EPSG:N" where it has a code; "" for None. InputError otherwise."""
    from ..errors import InputError

    if not text:
        return ""
    if text.strip().lower() == ELLIPSOIDAL:
        return ELLIPSOIDAL
    crs = _parsed(text)
    if crs is None or not crs.is_vertical:
        raise InputError(f"--vertical-datum {text!r}: not a vertical coordinate system PROJ "
                         "knows (give e.g. EPSG:5720 for NGF-IGN69 height, EPSG:5703 for "
                         "NAVD88, EPSG:5709 for NAP, or 'ellipsoidal')")
    return _spelled(crs)


def _spelled(crs) -> str:
    try:
        code = crs.to_epsg(min_confidence=70)
    except Exception:  # identification can fail deep in PROJ: then its WKT
        code = None
    return f"EPSG:{code}" if code else crs.to_wkt()
