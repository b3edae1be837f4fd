"""A per-chunk time limit (--chunk-timeout): the chunk's surface is computed in a forked child
process that is killed when the limit passes.

Open3D's Poisson is one long C++ call: no signal or flag reaches it in the same process, so the
only way to stop it is to stop its process. The child inherits the chunk's points (forked,
copy on write), never calls MPI, and hands its result back through a file (pickle); the rank
itself goes on with its next chunk. With no limit, chunks run in the rank itself (no fork).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import tempfile
import time
import traceback

from ..errors import ChildFailed, ChunkTimeout, MpireconError


def _child(work, path: str) -> None:
    try:
        outcome = ("ok", work())
    except BaseException as exc:  # noqa: BLE001 - handed to the parent whatever it is
        outcome = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc(),
                   exc if _picklable(exc) else None)
    with open(path, "wb") as fh:
        pickle.dump(outcome, fh, protocol=pickle.HIGHEST_PROTOCOL)


def _picklable(value) -> bool:
    try:
        pickle.dumps(value)
        return True
    except Exception:  # noqa: BLE001
        return False


def run_with_time_limit(work, seconds: float | None, what: str, scratch: str | None = None):
    """``work()``, within ``seconds`` (None: in this process, no limit). Raises ChunkTimeout
    when the limit passes (the child is killed), the child's own MpireconError when it raised
    one, or ChildFailed with its traceback for anything else (a crash included)."""
    if seconds is None:
        return work()
    fd, path = tempfile.mkstemp(prefix="mpirecon-chunk-", suffix=".pkl", dir=scratch)
    os.close(fd)
    try:
        child = multiprocessing.get_context("fork").Process(target=_child, args=(work, path),
                                                            daemon=True)
        start = time.monotonic()
        child.start()
        child.join(seconds)
        if child.is_alive():
            child.kill()
            child.join()
            raise ChunkTimeout(f"{what} took longer than --chunk-timeout {seconds:g} s and was "
                               "stopped")
        if child.exitcode != 0 or os.path.getsize(path) == 0:
            raise ChildFailed(f"{what}: its process died (exit status {child.exitcode}, after "
                              f"{time.monotonic() - start:.1f} s; out of memory?)", "")
        with open(path, "rb") as fh:
            outcome = pickle.load(fh)
    finally:
        os.remove(path)
    if outcome[0] == "ok":
        return outcome[1]
    _, message, text, exc = outcome
    if isinstance(exc, MpireconError):  # a known data problem: its message says it all
        raise exc
    raise ChildFailed(message, text)
