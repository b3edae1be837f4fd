"""What a run writes, said once: the merged mesh (its format from its extension), the JSON
report, one PLY per chunk (--tiles), the 3D Tiles tileset (--3dtiles), and the frame of the
mesh's vertices (--origin, --float32). ``check`` refuses what needs no file to refuse."""

from __future__ import annotations

from dataclasses import dataclass

from .formats import output_format
from .frame import check_frame


@dataclass(frozen=True)
class Outputs:
    mesh: str | None = None       # -o: .ply, .h5, .glb or .obj
    report: str | None = None     # --report
    tiles: str | None = None      # --tiles DIR: one PLY per chunk and an index
    tiles3d: str | None = None    # --3dtiles DIR
    origin: object = None         # --origin: "auto", "none" or (x, y, z)
    float32: bool = False         # --float32
    vertical_datum: str = ""      # --vertical-datum: the heights' datum, over the store's

    @property
    def frame_options(self) -> tuple:
        return self.origin, self.float32

    @property
    def written_beside(self) -> list[str]:
        """The files and directories where a killed run may have left temporary files."""
        return [p for p in (self.mesh, self.report, self.tiles) if p]

    def check(self) -> None:
        """ConfigError for a frame its mesh's format cannot have (output/frame.py)."""
        if self.mesh is not None:
            check_frame(output_format(self.mesh), self.origin, self.float32)
