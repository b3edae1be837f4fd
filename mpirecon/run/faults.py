"""Fault injection for the reliability tests: MPIRECON_INJECT_FAULT makes named chunks fail.

    MPIRECON_INJECT_FAULT=raise:3,7   chunks 3 and 7 raise an error (as a bad chunk would)
    MPIRECON_INJECT_FAULT=exit:5      the process computing chunk 5 dies at once (as a killed
                                      node would: no cleanup, no message to the other ranks)
    MPIRECON_INJECT_FAULT=hang:4      chunk 4 never finishes (for --chunk-timeout)

Read when a chunk starts, so a test sets it for one run only. A user's job that inherits the
variable from a test shell is never failed silently by it: every rank of a run where it is set
says so first, loudly, naming it (``announce``), the report records it, and a value that is
not one of the forms above is refused before any work.
"""

from __future__ import annotations

import logging
import os
import time

from ..errors import ConfigError
from ..parallel.collective import raise_if_any

VARIABLE = "MPIRECON_INJECT_FAULT"
KINDS = {"raise": "raise an error", "exit": "kill its process", "hang": "hang"}

log = logging.getLogger(__name__)


class InjectedFault(RuntimeError):
    pass


def _parsed(spec: str) -> tuple[str, list[int]]:
    kind, _, ids = spec.partition(":")
    try:
        chunks = [int(i) for i in ids.split(",")]
    except ValueError:
        chunks = []
    if kind not in KINDS or not chunks:
        raise ConfigError(f"{VARIABLE}={spec!r} is set in the environment: it is the test "
                          "suite's fault injection (raise:ID[,ID...], exit:ID, hang:ID), and "
                          f"this value is none of those; unset it ('unset {VARIABLE}') for a "
                          "real run")
    return kind, chunks


def announce(comm) -> str | None:
    """Collective: this rank's injection spec where the variable is set here (None where
    not), once it has warned that the injection is active and what it will do; a malformed
    value on any rank is the same ConfigError on every rank."""
    spec, error = os.environ.get(VARIABLE, ""), None
    try:
        if spec:
            _warn(comm.Get_rank(), spec, *_parsed(spec))
    except ConfigError as exc:
        error = exc
    raise_if_any(comm, error)
    return spec or None


def _warn(rank: int, spec: str, kind: str, chunks: list[int]) -> None:
    log.warning("rank %d: %s=%s is set: the test suite's fault injection is ACTIVE and will "
                "make chunk%s %s %s; unset it ('unset %s') unless this run is a test", rank,
                VARIABLE, spec, "s" if len(chunks) > 1 else "",
                ",".join(map(str, chunks)), KINDS[kind], VARIABLE)


def inject(chunk_id: int) -> None:
    spec = os.environ.get(VARIABLE, "")
    if not spec:
        return
    kind, chunks = _parsed(spec)
    if chunk_id not in chunks:
        return
    if kind == "exit":
        os._exit(137)  # like SIGKILL: nothing flushed, nothing said
    if kind == "hang":
        time.sleep(86400)
    if kind == "raise":
        raise InjectedFault(f"fault injected into chunk {chunk_id} ({VARIABLE}={spec})")
