"""Which writer an output path asks for, by its extension."""

from __future__ import annotations

import os

from ..errors import ConfigError

OUTPUT_FORMATS = {".ply": "ply", ".h5": "h5", ".hdf5": "h5", ".glb": "glb", ".obj": "obj"}


def output_format(path: str) -> str:
    """"ply", "h5", "glb" or "obj", from the output's extension."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in OUTPUT_FORMATS:
        raise ConfigError(f"{path}: output must end in .ply, .h5, .hdf5, .glb or .obj")
    return OUTPUT_FORMATS[ext]
