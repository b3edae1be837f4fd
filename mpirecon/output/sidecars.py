"""The coordinate system of a mesh file in a ``.prj`` beside it (``city.ply`` -> ``city.prj``),
in ESRI's WKT, which GIS tools (QGIS, ArcGIS, GDAL) read beside a file: a PLY header cannot hold
a whole WKT (readers built on RPly, Open3D's among them, abort on a header line past 1 kB), and
OBJ has no place for one."""

from __future__ import annotations

import os

from ..atomic import write_atomically
from ..store.crs import esri_wkt


def prj_path(mesh_path: str) -> str:
    return os.path.splitext(mesh_path)[0] + ".prj"


def write_prj(mesh_path: str, wkt: str) -> str:
    """The ``.prj`` of ``wkt`` beside ``mesh_path`` (written atomically); its path."""
    path = prj_path(mesh_path)
    text = esri_wkt(wkt)

    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text + "\n")

    write_atomically(path, write)
    return path
