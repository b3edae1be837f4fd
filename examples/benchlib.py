"""What the benchmark scripts share: running mpirecon under mpirun, and the example store."""

from __future__ import annotations

import glob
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
    from mpirecon.store import ingest

    store = os.path.join(folder, "montpellier.h5")
    ingest(EXAMPLE_TILES, store)
    return store
