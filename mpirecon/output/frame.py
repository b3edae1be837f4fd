"""The frame a mesh file's vertices are written in: georeferenced coordinates as they are
(float64), or less an origin that the file records, in float32 where the format or --float32
asks. Viewers (MeshLab, Blender, three.js, Cesium's glTF) work in float32: coordinates of
6.3e6 m keep only half a metre there, the same less an origin near the data keep a millimetre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class Frame:
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # subtracted from every vertex
    float32: bool = False

    @property
    def shifted(self) -> bool:
        return any(self.origin)

    def place(self, vertices: np.ndarray) -> np.ndarray:
        """The vertices in this frame (float64 less the origin, then float32 if asked)."""
        out = np.asarray(vertices, dtype=np.float64)
        if self.shifted:
            out = out - np.asarray(self.origin)
        return out.astype(np.float32) if self.float32 else out

    def words(self) -> str:
        """What a file's header says of the frame."""
        x, y, z = self.origin
        return f"origin {x!r} {y!r} {z!r} (add it to the vertices for the store's coordinates)"


def parse_origin(text: str | None):
    """--origin: None (not given), "auto", "none", or X,Y,Z."""
    if text is None or text in ("auto", "none"):
        return text
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(np.isfinite(values)):
        raise ConfigError(f"--origin must be auto, none or X,Y,Z, got {text!r}")
    return values


def auto_origin(bbox) -> tuple[float, float, float]:
    """The middle of the extent in x-y and its bottom in z, rounded to whole units: a round
    figure near every vertex."""
    x0, y0, z0, x1, y1, _ = bbox
    return (float(np.round((x0 + x1) / 2)), float(np.round((y0 + y1) / 2)),
            float(np.floor(z0)))


def check_frame(fmt: str, origin, float32: bool) -> None:
    """ConfigError where --origin and --float32 do not fit the output's format."""
    frame_for(fmt, origin, float32, (0.0,) * 6)


def frame_for(fmt: str, origin, float32: bool, bbox) -> Frame:
    """The frame of an output of format ``fmt`` ("ply", "h5", "glb", "obj"): glTF is float32
    less an origin (auto unless given); OBJ less an origin (auto unless given); PLY as it is,
    or float32 less an origin (auto unless given) with --float32; HDF5 as it is (float64: a
    processing format). ``origin``: parse_origin's value."""
    if fmt == "h5":
        if float32 or origin not in (None, "none"):
            raise ConfigError("--float32 and --origin are for .ply, .glb and .obj outputs; "
                              "the .h5 mesh keeps the store's float64 coordinates")
        return Frame()
    if fmt == "glb" or (fmt == "ply" and float32):
        if origin == "none":
            raise ConfigError("--origin none: float32 vertices need an origin near the data "
                              "(auto, or X,Y,Z)")
    wants = origin if origin is not None else (
        "auto" if fmt in ("glb", "obj") or float32 else "none")
    point = (0.0, 0.0, 0.0) if wants == "none" else (
        auto_origin(bbox) if wants == "auto" else tuple(wants))
    return Frame(point, float32=fmt == "glb" or (fmt == "ply" and float32))
