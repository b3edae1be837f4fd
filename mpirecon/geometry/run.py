"""The geometry every chunk of one run shares, fixed by the plan on rank 0 and broadcast: the
Poisson lattice (its finest cell and origin), the support radius and the point spacings, the
duplicate tolerance, the grid lines, the corner the decimation voxels are anchored at, and the
distributed solve's slabs. A
chunk meshed on its own (no run) measures its own instead."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RunGeometry:
    cell: float                  # finest Poisson cell (the point spacing: bpa, alpha)
    origin: tuple                # the lattice's origin, the same for every chunk
    support: float               # the support radius (x-y), the same for every chunk
    spacing: float | None        # the store's 3-D point spacing (bpa, alpha; None: Poisson)
    spacing_xy: float            # the store's x-y point spacing
    duplicates: float            # points closer than this to another are left out
    lines: tuple                 # grid lines (xs, ys), borders included; ys 2-D for k-d
    store_corner: tuple          # decimation voxels are anchored here, whatever the --bbox
    solve_layout: tuple | None = None  # the distributed solve's (slabs, partition depth)

    def resolved(self) -> dict:
        """The report's account of it (resolved.*)."""
        return {"cell": self.cell, "lattice_origin": list(self.origin),
                "support_radius": self.support, "point_spacing": self.spacing,
                "point_spacing_xy": self.spacing_xy, "duplicate_tolerance": self.duplicates,
                "grid_lines": {"x": np.asarray(self.lines[0], float).tolist(),
                               "y": np.asarray(self.lines[1], float).tolist()}}
