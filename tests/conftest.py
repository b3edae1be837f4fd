"""Shared fixtures. Serial tests run under plain pytest; tests in tests/mpi run under
``mpirun -n 2 python -m pytest --with-mpi -m mpi`` (see scripts/test.sh)."""

from __future__ import annotations

import glob
import os
import subprocess
import sys

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MONTPELLIER = sorted(glob.glob(os.path.join(REPO, "examples", "data", "montpellier", "*.laz")))


@pytest.fixture(scope="session")
def montpellier_files():
    assert len(MONTPELLIER) == 6, "the six Montpellier tiles must be in examples/data"
    return MONTPELLIER


@pytest.fixture(scope="session")
def montpellier_store(tmp_path_factory, montpellier_files):
    from mpirecon.store.ingest import ingest

    path = str(tmp_path_factory.mktemp("store") / "montpellier.h5")
    ingest(montpellier_files, path)
    return path


def mpi_env() -> dict:
    """Environment for a child mpirun: root allowed, and no variables of an MPI this test
    process may have initialised (a singleton's OMPI_*/PMIX_* would confuse the child)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PMI_", "HYDRA_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONUNBUFFERED="1")
    return env


def run_mpirecon(args, n=None, timeout=300, cwd=None):
    """Run ``mpirecon ARGS`` (under ``mpirun -n N`` when n is given); returns CompletedProcess."""
    cmd = [sys.executable, "-m", "mpirecon", *args]
    if n is not None:
        cmd = ["mpirun", "-n", str(n), "--bind-to", "none", *cmd]
    return subprocess.run(cmd, env=mpi_env(), capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


def plane_cloud(n=4000, size=10.0, seed=0, z=lambda x, y: 0.0 * x, noise=0.0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, size, n)
    y = rng.uniform(0, size, n)
    return np.column_stack([x, y, z(x, y) + rng.normal(0, noise, n) if noise else z(x, y)])
