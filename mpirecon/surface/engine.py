"""Open3D, the engine of the chunk-by-chunk Poisson solver, ball pivoting and alpha shapes: an
optional dependency (the "open3d" extra). The default path (ingest, normals, the distributed
solve, cut, weld, coverage, every output) never imports it, so mpirecon installs where
Open3D has no wheel: 0.20, the oldest whose Poisson takes mpirecon's parameters, needs glibc
2.35 (not RHEL 8 or 9), and no release has one for ppc64le.

A run that needs it is refused before any work, on every rank (poissonrecon/solve.py's
choose_solver), with the flag that needs it and the extra that installs it.
"""

from __future__ import annotations

import importlib.util

from ..config import refusal

EXTRA = "pip install 'mpirecon[open3d]'"


def open3d_installed() -> bool:
    """Whether an ``open3d`` module can be found, without importing it (which costs about a
    second and 100 MB a process)."""
    try:
        return importlib.util.find_spec("open3d") is not None
    except (ImportError, ValueError):
        return False


def open3d_problem() -> str | None:
    """Why Open3D cannot be used in this process (None: it imports)."""
    try:
        import open3d  # noqa: F401
    except ImportError as exc:  # not installed, or its shared libraries are missing
        return str(exc) or type(exc).__name__
    return None


def refuse_without_open3d(needed_by: str, problem: str):
    """The ConfigError of a run that needs Open3D where it does not import; ``needed_by``
    names what needs it with its flag ("--method bpa")."""
    return refusal(f"{needed_by} needs Open3D, which does not import here ({problem}): "
                   f"{EXTRA} installs it (Open3D 0.20; the default, --solver "
                   "distributed, needs none)")


def import_open3d(needed_by: str):
    """The open3d module, or the refusal that says what needed it and how to install it."""
    try:
        import open3d
    except ImportError as exc:
        raise refuse_without_open3d(needed_by, str(exc) or type(exc).__name__) from None
    return open3d
