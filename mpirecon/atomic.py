"""Outputs that appear complete or not at all: every file is written under a temporary name
beside its final one and renamed when complete; on any error the temporary file is removed.
Also the early check that an output can be created at all."""

from __future__ import annotations

import os
import socket

from .errors import OutputError


def temporary_name(path: str) -> str:
    """A name beside ``path`` that no other process uses (host and pid: the jobs of an array
    may share a directory over a network file system)."""
    return f"{path}.tmp-{socket.gethostname()}-{os.getpid()}"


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
