"""Open3D, the engine of the chunk-by-chunk Poisson solver, ball pivoting and alpha shapes: an
optional dependency (the "open3d" extra). The default path (ingest, normals, the distributed
solve, cut, weld, coverage, every output) never imports it, so mpirecon installs where
Open3D has no wheel: 0.20, the oldest whose Poisson takes mpirecon's parameters, needs glibc
2.35 (not RHEL 8 or 9); 0.18, enough for ball pivoting and alpha shapes, glibc 2.27 and
Python 3.11 at most; no release has one for ppc64le.

A run that needs it is refused before any work, on every rank (poissonrecon/solve.py's
choose_solver), with the flag that needs it and the extra that installs it.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import re

from ..config import refusal

EXTRA = "pip install 'mpirecon[open3d]'"
# the first Open3D whose Poisson takes the full depth, the samples per node and the point
# weight mpirecon passes; ball pivoting and alpha shapes run on 0.18 (the oldest with wheels
# for glibc 2.27: RHEL 8 and 9, up to Python 3.11) and newer
POISSON_SINCE = (0, 20)


def open3d_installed(poisson: bool = False) -> bool:
    """Whether an ``open3d`` module can be found (with ``poisson``: of a release whose Poisson
    mpirecon can call), without importing it (which costs about a second and 100 MB a
    process)."""
    try:
        found = importlib.util.find_spec("open3d") is not None
    except (ImportError, ValueError):
        return False
    if not found or not poisson:
        return found
    version = _installed_version()
    return version is None or _release(version) >= POISSON_SINCE  # unknown: let it try


def _installed_version() -> str | None:
    for name in ("open3d", "open3d-cpu"):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return None


def _release(version: str) -> tuple[int, int]:
    numbers = [int(n) for n in re.findall(r"\d+", version)[:2]]
    return tuple(numbers + [0] * (2 - len(numbers)))


def open3d_problem(poisson: bool = False) -> str | None:
    """Why Open3D cannot be used in this process, as the end of a sentence that begins with
    what needs it (None: it imports, and with ``poisson`` its Poisson takes mpirecon's
    parameters)."""
    try:
        import open3d
    except ImportError as exc:  # not installed, or its shared libraries are missing
        return f"needs Open3D, which does not import here ({str(exc) or type(exc).__name__})"
    if poisson and _release(open3d.__version__) < POISSON_SINCE:
        return (f"needs Open3D {POISSON_SINCE[0]}.{POISSON_SINCE[1]} or newer, whose Poisson "
                f"takes a full depth, samples per node and a point weight; this is "
                f"{open3d.__version__}")
    return None


def refuse_without_open3d(needed_by: str, problem: str):
    """The ConfigError of a run that needs Open3D where it cannot be used; ``needed_by`` names
    what needs it with its flag ("--method bpa"), ``problem`` is open3d_problem's."""
    return refusal(f"{needed_by} {problem}: {EXTRA} installs it where it has a wheel (0.20 "
                   "needs glibc 2.35; on older systems 0.18 runs ball pivoting and alpha "
                   "shapes only); the default, --solver distributed, needs none")


def import_open3d(needed_by: str, poisson: bool = False):
    """The open3d module, or the refusal that says what needed it and how to install it."""
    problem = open3d_problem(poisson)
    if problem is not None:
        raise refuse_without_open3d(needed_by, problem)
    import open3d

    return open3d
