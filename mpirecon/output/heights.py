"""Heights on the globe: a survey's gravity-related heights moved to the ellipsoid for 3D Tiles.

Surveys record heights above a geoid model (NGF-IGN69 in France, NAVD88, NAP): a globe takes
heights above the WGS 84 ellipsoid, and the two differ by the geoid undulation N, tens of
metres (about 50 m at Montpellier, from -106 to +85 m over the Earth). ``height_model`` takes
the store's system and the heights' vertical datum (the store's, from a compound system or
ingest's --vertical-datum, or reconstruct's) and picks the best way PROJ has here:

    national   PROJ's own transformation from that datum to the ellipsoid, where its grid is
               installed (fr_ign_RAF20.tif for NGF-IGN69; PROJ_DATA or PROJ's data dirs)
    EGM96      the global geoid model (egm96_15.gtx: Debian's and Ubuntu's proj-data, which
               bootstrap installs), where the datum's own grid is missing: within about a
               metre of a national geoid (the datum's own offset and EGM96's resolution)
    none       no grid at all: the heights are left as they are, and the log says how far off
               they may be

A store whose datum is unsaid is taken as ellipsoidal, with a warning that gives the EGM96
undulation there (what the tileset is off by if its heights are, as usual, gravity-related);
"ellipsoidal" says so and silences it. The choice is recorded in the tileset and the report.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import warnings
from dataclasses import dataclass

import numpy as np

from ..store.crs import ELLIPSOIDAL, horizontal_of

log = logging.getLogger(__name__)

EGM96 = "egm96_15.gtx"
UNDULATION_RANGE_M = (-106.0, 85.0)  # EGM96's over the Earth
SYSTEM_GRIDS = ("/usr/share/proj", "/usr/local/share/proj")  # proj-data's, if PROJ lacks them


@dataclass(frozen=True)
class HeightModel:
    """How the store's heights become heights above the ellipsoid: ``method`` "national",
    "egm96" or "none", with the ``grid`` it used and the ``warning`` it gave (None: none)."""

    vertical_datum: str
    method: str
    grid: str | None
    description: str
    warning: str | None = None
    undulation_m: float | None = None  # N at the tileset's middle (or what it would be)

    def record(self) -> dict:
        """For the tileset's extras and the report's ``resolved.heights``."""
        return {"vertical_datum": self.vertical_datum or None, "method": self.method,
                "grid": self.grid, "transformation": self.description,
                "undulation_at_middle_m": (None if self.undulation_m is None
                                           else round(self.undulation_m, 3)),
                "warning": self.warning}


def height_model(crs: str, vertical_datum: str, middle) -> tuple[HeightModel, object]:
    """The model for a store of system ``crs`` whose heights are above ``vertical_datum``
    ("EPSG:N", a WKT, "ellipsoidal" or "": unsaid), and the pyproj transformer that takes the
    store's (x, y, z) to (longitude, latitude, height above the WGS 84 ellipsoid). ``middle``:
    the extent's middle, where the undulation is quoted."""
    from pyproj import CRS, Transformer

    _find_system_grids()
    horizontal = CRS.from_user_input(horizontal_of(crs))
    plain = Transformer.from_crs(horizontal, "EPSG:4979", always_xy=True)  # z kept as it is
    lon, lat, _ = plain.transform(*np.asarray(middle, dtype=np.float64))
    egm96 = _egm96()
    here = None if egm96 is None else float(egm96.transform(lon, lat, 0.0)[2])
    if vertical_datum == ELLIPSOIDAL:
        return HeightModel(ELLIPSOIDAL, "none", None, "the heights are ellipsoidal"), plain
    if not vertical_datum:
        if here is None:
            off = (f"from {UNDULATION_RANGE_M[0]:g} to +{UNDULATION_RANGE_M[1]:g} m, the geoid's "
                   "range; no geoid grid is installed to say how much here")
        else:
            off = f"by {here:.1f} m here (EGM96's geoid undulation at the tileset's middle)"
        warning = ("the store does not say its heights' vertical datum, so the 3D Tiles take "
                   "them as ellipsoidal; if they are gravity-related (most surveys' are), the "
                   f"tileset sits too low {off}: give --vertical-datum EPSG:N (e.g. EPSG:5720 "
                   "NGF-IGN69, EPSG:5703 NAVD88, EPSG:5709 NAP), or --vertical-datum "
                   "ellipsoidal where they are")
        return HeightModel("", "none", None, "unsaid: taken as ellipsoidal", warning,
                           here), plain
    national = _national(horizontal, vertical_datum)
    if national is not None:
        transformer, grids = national
        n = float(transformer.transform(*middle[:2], 0.0)[2]) - float(
            plain.transform(*middle[:2], 0.0)[2])
        return HeightModel(vertical_datum, "national", ", ".join(grids),
                           transformer.description, None, n), transformer
    missing = _missing_grids(horizontal, vertical_datum)
    why = (f"PROJ's grid for {vertical_datum} ({', '.join(missing)}, from cdn.proj.org; put it "
           "in PROJ_DATA) is not installed" if missing
           else f"PROJ knows no grid for {vertical_datum}")
    if egm96 is None:
        warning = (f"{why}, nor EGM96's ({EGM96}: Debian's proj-data): the 3D Tiles keep the "
                   f"heights as they are, off the ellipsoid by the geoid undulation, from "
                   f"{UNDULATION_RANGE_M[0]:g} to +{UNDULATION_RANGE_M[1]:g} m")
        return HeightModel(vertical_datum, "none", None, "no geoid grid", warning), plain
    warning = (f"{why}: the 3D Tiles use EGM96's global geoid instead, within about a metre "
               "of the datum's own")
    return (HeightModel(vertical_datum, "egm96", EGM96, f"EGM96 ({EGM96}) for {vertical_datum}",
                        warning, here),
            _Chained(plain, egm96, _vertical_unit(vertical_datum)))


class _Chained:
    """The store's (x, y) to longitude and latitude, and its heights (in the datum's unit)
    raised by EGM96's undulation there: what a pyproj transformer gives."""

    def __init__(self, plain, egm96, unit: float):
        self.plain, self.egm96, self.unit = plain, egm96, unit

    def transform(self, x, y, z):
        lon, lat, _ = self.plain.transform(x, y, np.zeros_like(np.asarray(x, np.float64)))
        return self.egm96.transform(lon, lat, np.asarray(z, np.float64) * self.unit)


@functools.lru_cache(maxsize=1)
def _find_system_grids() -> None:
    """PROJ's data dirs (pyproj's own, PROJ_DATA) and, after them, the system's proj-data."""
    import pyproj

    dirs = pyproj.datadir.get_data_dir().split(os.pathsep)
    for folder in SYSTEM_GRIDS:
        if os.path.isdir(folder) and folder not in dirs:
            pyproj.datadir.append_data_dir(folder)


@functools.lru_cache(maxsize=1)
def _egm96():
    """A transformer (longitude, latitude, h) -> (..., h + N) by EGM96, or None without its
    grid."""
    from pyproj import Transformer
    from pyproj.exceptions import ProjError

    try:
        egm96 = Transformer.from_pipeline(
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            f"+step +proj=vgridshift +grids={EGM96} +multiplier=1 "
            "+step +proj=unitconvert +xy_in=rad +xy_out=deg")
        if not np.isfinite(egm96.transform(0.0, 0.0, 0.0)[2]):
            return None
        return egm96
    except ProjError:
        return None


def _national(horizontal, vertical_datum: str):
    """PROJ's best transformation here from the store's system with ``vertical_datum`` to
    WGS 84's longitude, latitude and ellipsoidal height that moves the heights by a grid
    (not a "ballpark" one, which leaves them as they are), and the grids it uses; or None."""
    group = _group(horizontal, vertical_datum)
    for transformer in group.transformers:
        if "ballpark vertical" in transformer.description.lower():
            continue
        grids = _grids_of(transformer)
        if grids:
            return transformer, grids
    return None


def _missing_grids(horizontal, vertical_datum: str) -> list[str]:
    """The grids of PROJ's transformations for ``vertical_datum`` that are not installed."""
    names: list[str] = []
    for op in _group(horizontal, vertical_datum).unavailable_operations:
        names += [g.short_name for g in op.grids if g.short_name not in names]
    return names


def _group(horizontal, vertical_datum: str):
    """PROJ's transformations from the store's system with ``vertical_datum`` to WGS 84's
    longitude, latitude and ellipsoidal height, the available ones first, best first."""
    from pyproj import CRS
    from pyproj.crs import CompoundCRS
    from pyproj.transformer import TransformerGroup

    source = CompoundCRS(f"{horizontal.name} + {vertical_datum}",
                         [horizontal, CRS.from_user_input(vertical_datum)])
    with warnings.catch_warnings():  # pyproj warns when the best one's grid is missing
        warnings.simplefilter("ignore")
        return TransformerGroup(source, "EPSG:4979", always_xy=True)


def _grids_of(transformer) -> list[str]:
    """The grid files a transformer reads (its PROJ string's +grids=, +geoidgrids=)."""
    found = re.findall(r"(?:^|\s)\+?(?:geoid)?grids=(\S+)", transformer.definition or "")
    return sorted(set(found))


def _vertical_unit(vertical_datum: str) -> float:
    """Metres per unit of the datum's height axis (1 for metres; 0.3048006 for US feet)."""
    from pyproj import CRS

    axes = CRS.from_user_input(vertical_datum).axis_info
    return float(axes[0].unit_conversion_factor) if axes else 1.0
