"""No root: a fresh copy of the repository installs with ``MPIRECON_SKIP_APT=1 bash
scripts/bootstrap.sh`` as a cluster user does (docs/usage.md, "Installing on a cluster with
modules"): as an unprivileged user, into a new virtual environment on the newest Python that
``requires-python`` claims, with MPI and parallel HDF5 found as modules provide them (``PATH``,
``HDF5_DIR``, ``LD_LIBRARY_PATH``), no system package installed and no Open3D; then the
default reconstruct of one tile of the example block runs in it, as that user.

Run as root (CI), the user is ``nobody`` (setpriv) and the Python a copy of the interpreter's
installation in a folder of its own, as a Python module would be; run as another user, that
user and the interpreter in place. Slow: h5py and the solver are built (about 10 minutes on
2 cores)."""

from __future__ import annotations

import glob
import json
import os
import shutil
import subprocess
import tempfile

import pytest
from conftest import MONTPELLIER, REPO, claimed_pythons

NOBODY = 65534


def python_prefix(version: str) -> str:
    """The installation prefix of a Python ``version``: on PATH, or one pyenv holds (its shim
    answers only for the versions pyenv has selected)."""
    candidates = [shutil.which(f"python{version}")] + sorted(glob.glob(os.path.expanduser(
        f"~/.pyenv/versions/{version}*/bin/python{version}")))
    for found in filter(None, candidates):
        proc = subprocess.run([found, "-c", "import sys; print(sys.base_prefix)"],
                              capture_output=True, text=True)
        if proc.returncode == 0:
            return proc.stdout.strip()
    pytest.fail(f"the install test needs Python {version} (the newest requires-python claims) "
                f"as python{version} on PATH or in pyenv")


def repository_copy(dest: str) -> None:
    """What a clone of this checkout holds: its tracked files and the new ones git does not
    ignore (so that uncommitted work is what is tested)."""
    files = subprocess.check_output(["git", "ls-files", "-co", "--exclude-standard", "-z"],
                                    cwd=REPO).decode().split("\0")
    for name in filter(None, files):
        source = os.path.join(REPO, name)
        if not os.path.isfile(source):  # deleted in the working tree
            continue
        target = os.path.join(dest, name)
        os.makedirs(os.path.dirname(target), exist_ok=True)
        shutil.copy2(source, target)


def module_tree(root: str) -> dict:
    """The folders a site's MPI and HDF5 modules would put in the environment, made of links
    to this machine's Open MPI and parallel HDF5: mpicc and mpirun on PATH, the HDF5 prefix as
    HDF5_DIR, its libraries on LD_LIBRARY_PATH."""
    mpi_bin = os.path.join(root, "modules", "openmpi", "bin")
    os.makedirs(mpi_bin)
    for tool in ("mpicc", "mpicxx", "mpirun", "mpiexec", "ompi_info"):
        found = shutil.which(tool)
        assert found, f"{tool} not found: the install test needs Open MPI's programs"
        os.symlink(os.path.realpath(found), os.path.join(mpi_bin, tool))
    # Debian's hdf5-openmpi.pc names its own folders first (then Open MPI's)
    includedir = subprocess.check_output(["pkg-config", "--cflags-only-I", "hdf5-openmpi"],
                                         text=True).split()[0].removeprefix("-I")
    libdir = subprocess.check_output(["pkg-config", "--libs-only-L", "hdf5-openmpi"],
                                     text=True).split()[0].removeprefix("-L")
    assert os.path.isfile(os.path.join(includedir, "hdf5.h")), includedir
    assert any(n.startswith("libhdf5.so") for n in os.listdir(libdir)), libdir
    hdf5 = os.path.join(root, "modules", "hdf5-parallel")
    os.makedirs(hdf5)
    os.symlink(includedir, os.path.join(hdf5, "include"))
    os.symlink(libdir, os.path.join(hdf5, "lib"))
    return {"mpi_bin": mpi_bin, "HDF5_DIR": hdf5}


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_a_fresh_clone_installs_without_root_and_reconstructs_without_open3d():
    newest = claimed_pythons()[1]
    prefix = python_prefix(newest)
    root = tempfile.mkdtemp(prefix="mpirecon-install-", dir="/tmp")
    try:
        os.chmod(root, 0o755)
        clone, home, tmp, out = (os.path.join(root, d) for d in ("clone", "home", "tmp", "out"))
        for d in (home, tmp, out):
            os.makedirs(d)
        repository_copy(clone)
        modules = module_tree(root)
        as_root = os.geteuid() == 0
        if as_root:  # the interpreter as a module would install it, readable by nobody
            shutil.copytree(prefix, os.path.join(root, "python"), symlinks=True)
            prefix = os.path.join(root, "python")
            subprocess.check_call(["chown", "-R", f"{NOBODY}:{NOBODY}", root])
        env = user_environment(prefix, modules, home, tmp)
        # CFLAGS: h5py's C compiled at -O1 without debug information: the same build path,
        # about 2.5 minutes where its -O3 -g default took 5 (2026-12-24, 2 cores)
        env.update(PYTHON=os.path.join(prefix, "bin", f"python{newest}"), MPIRECON_SKIP_APT="1",
                   MPIRECON_EXTRAS="", MPIRECON_NPM="0", MPIRECON_SOLVER_PROFILE="0",
                   CFLAGS="-O1 -g0")
        user = ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"] \
            if as_root else []

        def run(cmd, timeout):
            proc = subprocess.run(user + cmd, env=env, cwd=clone, capture_output=True,
                                  text=True, timeout=timeout)
            assert proc.returncode == 0, f"{cmd[:3]} failed:\n{proc.stdout[-3000:]}\n" \
                                         f"{proc.stderr[-3000:]}"
            return proc

        bootstrap = run(["bash", "scripts/bootstrap.sh"], 2000)
        said = bootstrap.stdout + bootstrap.stderr
        print(said[-2000:])
        assert "installing system packages" not in said
        assert f"against {modules['HDF5_DIR']}" in said  # the module's HDF5, not pkg-config
        venv_python = os.path.join(clone, ".venv", "bin", "python")
        facts = json.loads(run([venv_python, "-c", FACTS], 60).stdout)
        assert facts["python"] == newest and facts["h5py_mpi"] and not facts["open3d"]
        assert facts["prefix"].startswith(root) and facts["mpicc"].startswith(root)

        store, mesh = os.path.join(out, "m.h5"), os.path.join(out, "m.ply")
        report = os.path.join(out, "m.json")
        mpirun = ["mpirun", "-n", "2", "--bind-to", "none", venv_python, "-m", "mpirecon"]
        # one tile of the example (73,355 points): that the installed environment runs the
        # default path; the whole block without Open3D is tests/test_end_to_end.py's
        run(mpirun + ["ingest", MONTPELLIER[0], "-o", store], 600)
        run(mpirun + ["reconstruct", store, "-o", mesh, "--grid", "2x1", "--depth", "8",
                      "--threads", "1", "--report", report,
                      "--3dtiles", os.path.join(out, "tiles")], 900)
        with open(report) as fh:
            got = json.load(fh)
        solver = got["resolved"]["solver"]
        assert solver["used"] == "distributed" and not solver.get("falls_back")
        assert got["totals"]["triangles"] > 300_000  # 366,846 measured
        assert os.path.exists(os.path.join(out, "tiles", "tileset.json"))
        print(json.dumps({**facts, "solver": solver, "triangles": got["totals"]["triangles"]}))
    finally:
        shutil.rmtree(root, ignore_errors=True)


FACTS = """
import importlib.util, json, shutil, sys, h5py
print(json.dumps({"python": "%d.%d" % sys.version_info[:2], "prefix": sys.base_prefix,
                  "h5py_mpi": bool(h5py.get_config().mpi), "mpicc": shutil.which("mpicc"),
                  "open3d": importlib.util.find_spec("open3d") is not None}))
"""


def user_environment(prefix: str, modules: dict, home: str, tmp: str) -> dict:
    """A cluster user's environment: the Python and MPI modules first on PATH, HDF5_DIR and
    the libraries' folders, their own HOME and TMPDIR; the registry's settings kept (pip's
    PIP_* variables and certificates), nothing of this process's MPI or virtual env."""
    keep = {k: v for k, v in os.environ.items()
            if k.startswith(("PIP_", "SSL_", "REQUESTS_", "http_", "https_", "HTTP_", "HTTPS_",
                             "no_proxy", "NO_PROXY", "LANG", "LC_"))}
    hdf5 = modules["HDF5_DIR"]
    return dict(keep, HOME=home, TMPDIR=tmp, USER="nobody",
                PATH=os.pathsep.join([os.path.join(prefix, "bin"), modules["mpi_bin"],
                                      "/usr/local/bin", "/usr/bin", "/bin"]),
                LD_LIBRARY_PATH=os.pathsep.join([os.path.join(prefix, "lib"),
                                                 os.path.join(hdf5, "lib")]),
                HDF5_DIR=hdf5, PYTHONUNBUFFERED="1")
