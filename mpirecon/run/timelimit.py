"""A per-chunk time limit (--chunk-timeout): the chunk's surface is computed in a child process
that is killed when the limit passes.

Open3D's Poisson is one long C++ call: no signal or flag reaches it in the same process, so the
only way to stop it is to stop its process. The child is a fresh interpreter spawned without
copying the rank (parallel/spawn.py: a fork of an MPI rank is unsafe on RDMA networks):

    python -m mpirecon.run.timelimit TASK OUT

TASK (in a temporary directory of its own) holds the work as a pickled function and its
arguments (the chunk's points among them); the child never starts MPI (the launcher's
variables are not passed on, and mpi4py is told not to initialise). It streams what it logs
to OUT, then its outcome; the rank replays the log records into its own logging (the chunk's
log file included) and goes on with its next chunk. Its start (the interpreter, Open3D's
import) counts in the limit. With no limit, chunks run in the rank itself.
"""

from __future__ import annotations

import logging
import os
import pickle
import shutil
import sys
import time
import traceback

from ..atomic import temporary_dir
from ..errors import ChildFailed, ChunkTimeout, MpireconError
from ..parallel.spawn import python_executable, spawn

# variables by which MPI launchers tell a process it is a rank: not for the child
LAUNCHER_PREFIXES = ("OMPI_", "PMIX_", "PMI_", "OPAL_", "HYDRA_", "I_MPI_", "MPI_LOCALNRANKS")


def run_with_time_limit(task, args: tuple, seconds: float | None, what: str,
                        scratch: str | None = None):
    """``task(*args)``, within ``seconds`` (None: in this process, no limit). ``task`` is a
    module-level function (it travels by name). Raises ChunkTimeout when the limit passes (the
    child is killed), the child's own MpireconError when it raised one, or ChildFailed with
    its traceback for anything else (a crash included)."""
    if seconds is None:
        return task(*args)
    folder = temporary_dir("chunk", scratch)  # named so that a killed run's is found
    task_path, out_path = os.path.join(folder, "task"), os.path.join(folder, "out")
    start, child = time.monotonic(), None
    try:
        with open(task_path, "wb") as fh:
            level = logging.getLogger("mpirecon").getEffectiveLevel()
            pickle.dump((task, args, level), fh, protocol=pickle.HIGHEST_PROTOCOL)
        child = spawn([python_executable(), "-m", __name__, task_path, out_path],
                      env=_child_environment())
        code = child.wait(seconds)
        timed_out = code is None
        if timed_out:
            child.kill()
        records, outcome = _read_stream(out_path)
    finally:
        if child is not None:
            child.kill()  # a no-op when it ended; else the rank was told to stop meanwhile
        shutil.rmtree(folder, ignore_errors=True)
    for record in records:  # what the child logged, as if the rank had
        logging.getLogger(record.name).handle(record)
    if timed_out:
        raise ChunkTimeout(f"{what} took longer than --chunk-timeout {seconds:g} s and was "
                           "stopped")
    if code != 0 or outcome is None:
        raise ChildFailed(f"{what}: its process died (exit status {code}, after "
                          f"{time.monotonic() - start:.1f} s; out of memory?)", "")
    if outcome[0] == "ok":
        return outcome[1]
    _, message, text, exc = outcome
    if isinstance(exc, MpireconError):  # a known data problem: its message says it all
        raise exc
    raise ChildFailed(message, text)


def _child_environment() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(LAUNCHER_PREFIXES)}
    package_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    return env


def _read_stream(path: str):
    """(log records, outcome or None) from the child's OUT file, as far as it got."""
    records, outcome = [], None
    try:
        with open(path, "rb") as fh:
            while True:
                try:
                    item = pickle.load(fh)
                except (EOFError, pickle.UnpicklingError):
                    break
                if item[0] == "log":
                    records.append(logging.makeLogRecord(item[1]))
                else:
                    outcome = item
    except OSError:
        pass
    return records, outcome


# ---- the child's side ------------------------------------------------------------------------

class _RecordsTo(logging.Handler):
    """In the child: each log record, made plain (message formatted, traceback as text), onto
    the OUT stream at once, so that a child killed later has still said what it did."""

    def __init__(self, stream):
        super().__init__()
        self.stream = stream

    def emit(self, record: logging.LogRecord) -> None:
        plain = dict(record.__dict__, msg=record.getMessage(), args=None, exc_info=None)
        if record.exc_info and not record.exc_text:
            plain["exc_text"] = logging.Formatter().formatException(record.exc_info)
        pickle.dump(("log", plain), self.stream, protocol=pickle.HIGHEST_PROTOCOL)
        self.stream.flush()


def _picklable(value) -> bool:
    try:
        pickle.dumps(value)
        return True
    except Exception:  # noqa: BLE001
        return False


def _child_main(task_path: str, out_path: str) -> None:
    try:  # nothing in the child may start MPI as if it were the rank
        import mpi4py
        mpi4py.rc.initialize = False
        mpi4py.rc.finalize = False
    except ImportError:
        pass
    with open(out_path, "wb") as out:
        logger = logging.getLogger("mpirecon")
        logger.addHandler(_RecordsTo(out))
        logger.propagate = False
        try:
            with open(task_path, "rb") as fh:
                task, args, level = pickle.load(fh)
            logger.setLevel(level)
            outcome = ("ok", task(*args))
        except BaseException as exc:  # noqa: BLE001 - handed to the parent whatever it is
            outcome = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc(),
                       exc if _picklable(exc) else None)
        pickle.dump(outcome, out, protocol=pickle.HIGHEST_PROTOCOL)


if __name__ == "__main__":
    _child_main(*sys.argv[1:3])
