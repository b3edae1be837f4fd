"""Processes as /proc shows them, for the tests that follow real processes (Linux)."""

from __future__ import annotations

import os


def stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (state first), or None."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def alive(pid: int) -> bool:
    """Running (or stopped): neither gone nor a zombie."""
    fields = stat_fields(pid)
    return fields is not None and fields[0] != "Z"


def session(sid: int) -> dict[int, str]:
    """The live processes of session ``sid`` (orphans included): pid -> program name."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        fields = stat_fields(int(entry))
        if fields is None or fields[0] == "Z" or int(fields[3]) != sid:
            continue
        try:
            found[int(entry)] = os.path.basename(os.readlink(f"/proc/{entry}/exe"))
        except OSError:  # exiting, or not ours to read: still one of the session's
            found[int(entry)] = ""
    return found
