"""What the benchmark scripts share: running mpirecon under mpirun, the example store, a mesh
compared with a reference near seam lines, and the printed table with its JSON."""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE_TILES = sorted(glob.glob(os.path.join(REPO, "examples", "data", "montpellier",
                                              "*.laz")))


def mpi_env() -> dict:
    """Open MPI as root, and more ranks than cores."""
    return dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                OMPI_MCA_rmaps_base_oversubscribe="1")


def run_mpirecon(ranks: int, *args: str, **kwargs) -> subprocess.CompletedProcess:
    """``mpirun -n RANKS python -m mpirecon ARGS``; keyword arguments go to subprocess.run."""
    cmd = ["mpirun", "-n", str(ranks), "--bind-to", "none", sys.executable, "-m", "mpirecon",
           *map(str, args)]
    return subprocess.run(cmd, env=mpi_env(), **kwargs)


def example_store(folder: str) -> str:
    """The six Montpellier tiles ingested into FOLDER/montpellier.h5."""
    sys.path.insert(0, REPO)
    from mpirecon.store.ingest import ingest

    store = os.path.join(folder, "montpellier.h5")
    ingest(EXAMPLE_TILES, store)
    return store


def seam_comparison(mesh, reference, seams, cell: float) -> tuple[dict, dict, dict]:
    """``mesh`` against ``reference`` near the seam lines: both meshes' seam_figures, and the
    near-seam ratio with the distance between the two (both ways, the larger) in cells."""
    import numpy as np

    sys.path.insert(0, REPO)
    from mpirecon.geometry.distance import mesh_to_mesh
    from mpirecon.merge.quality import seam_figures

    fig, ref = seam_figures(mesh, seams), seam_figures(reference, seams)
    d_ab = mesh_to_mesh(mesh, reference) / cell
    d_ba = mesh_to_mesh(reference, mesh) / cell
    compared = {
        "near_seam_ratio": round(fig["boundary_edges_near_seams"]
                                 / max(ref["boundary_edges_near_seams"], 1), 3),
        "distance_mean_cells": round(float(max(d_ab.mean(), d_ba.mean())), 3),
        "distance_p95_cells": round(float(max(np.quantile(d_ab, 0.95),
                                              np.quantile(d_ba, 0.95))), 3),
    }
    return fig, ref, compared


def print_table(head: list[str], rows: list[list]) -> None:
    """Right-aligned columns of ten."""
    print(" ".join(f"{h:>10}" for h in head))
    for values in rows:
        print(" ".join(f"{v:>10}" for v in values))


def write_json(path: str | None, rows) -> None:
    if path:
        with open(path, "w") as fh:
            json.dump(rows, fh, indent=2)
