"""Outputs that appear complete or not at all: every file is written under a temporary name
beside its final one and renamed when complete; on any error the temporary file is removed.
Temporary directories carry their maker's host and pid too, so that what a killed run left
(SIGKILL gives no time to clean up) is recognised and removed by the next run on that host
(remove_leftovers). Also the early check that an output can be created at all."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile

from .errors import OutputError

DIR_PREFIX = ".mpirecon-"  # every temporary directory: .mpirecon-KIND-HOST-PID-RANDOM


def temporary_name(path: str) -> str:
    """A name beside ``path`` that no other process uses (host and pid: the jobs of an array
    may share a directory over a network file system)."""
    return f"{path}.tmp-{socket.gethostname()}-{os.getpid()}"


def temporary_dir(kind: str, directory: str | None) -> str:
    """A new directory ``.mpirecon-KIND-HOST-PID-RANDOM`` in ``directory``."""
    return tempfile.mkdtemp(prefix=f"{DIR_PREFIX}{kind}-{socket.gethostname()}-{os.getpid()}-",
                            dir=directory)


def _maker(name: str) -> tuple[str, int] | None:
    """(host, pid) of the process that made this temporary file or directory, from its name."""
    if ".tmp-" in name:
        host, _, pid = name.rsplit(".tmp-", 1)[1].rpartition("-")
    elif name.startswith(DIR_PREFIX) and name.count("-") >= 4:
        host, pid = name[len(DIR_PREFIX):].split("-", 1)[1].rsplit("-", 2)[:2]
    else:
        return None
    return (host, int(pid)) if pid.isdigit() and host else None


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: only asks whether it exists
    except ProcessLookupError:
        return True
    except PermissionError:  # someone else's live process
        pass
    try:  # a zombie has ended too (a container's init may be slow to reap a killed job's)
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def remove_leftovers(directory: str) -> list[str]:
    """Temporary files and directories in ``directory`` that a process of this host made and
    that is gone (a run killed with SIGKILL), removed; their names. Those of other hosts, and
    of live processes, are left alone."""
    host, removed = socket.gethostname(), []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for name in names:
        maker = _maker(name)
        if maker is None or maker[0] != host or not _gone(maker[1]):
            continue
        path = os.path.join(directory, name)
        taken = f"{path}.removing-{os.getpid()}"
        try:  # one remover however many ranks of this host try: the one whose rename worked
            os.rename(path, taken)
        except OSError:
            continue
        if os.path.isdir(taken) and not os.path.islink(taken):
            shutil.rmtree(taken, ignore_errors=True)
        else:
            os.remove(taken)
        removed.append(name)
    return removed


def write_atomically(path: str, write) -> None:
    """``write(tmp)`` fills a temporary file beside ``path``, which is then renamed to it; on
    any error the temporary file is removed and the error raised."""
    tmp = temporary_name(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def check_directory(path: str, what: str = "output") -> None:
    """Fail early, before any work, when ``path`` cannot be created in its directory."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(directory):
        raise OutputError(f"{path}: {what} directory {directory} does not exist")
    if not os.access(directory, os.W_OK):
        raise OutputError(f"{path}: {what} directory {directory} is not writable")
    if os.path.isdir(path):
        raise OutputError(f"{path}: is a directory")
