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


def project() -> dict:
    """pyproject.toml's [project] table."""
    import tomllib

    with open(os.path.join(REPO, "pyproject.toml"), "rb") as fh:
        return tomllib.load(fh)["project"]


def claimed_pythons() -> tuple[str, str]:
    """The oldest and the newest Python that ``requires-python`` (">=3.A,<3.B") claims."""
    import re

    spec = project()["requires-python"]
    low, high = re.search(r">=\s*3\.(\d+)", spec), re.search(r"<\s*3\.(\d+)", spec)
    assert low and high, f"requires-python must bound both ends, got {spec!r}"
    return f"3.{low.group(1)}", f"3.{int(high.group(1)) - 1}"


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


def run_mpirecon(args, n=None, timeout=300, cwd=None, env=None):
    """Run ``mpirecon ARGS`` (under ``mpirun -n N`` when n is given; in ``env``, default
    mpi_env()); returns CompletedProcess."""
    cmd = [sys.executable, "-m", "mpirecon", *args]
    if n is not None:
        cmd = ["mpirun", "-n", str(n), "--bind-to", "none", *cmd]
    return subprocess.run(cmd, env=env or mpi_env(), capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def without_open3d() -> dict:
    """mpi_env() with Open3D made impossible to import in every process (tests/no_open3d)."""
    env = mpi_env()
    hide = os.path.join(REPO, "tests", "no_open3d")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [hide, env.get("PYTHONPATH")]))
    return env


def plane_cloud(n=4000, size=10.0, seed=0, z=lambda x, y: 0.0 * x, noise=0.0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, size, n)
    y = rng.uniform(0, size, n)
    return np.column_stack([x, y, z(x, y) + rng.normal(0, noise, n) if noise else z(x, y)])
