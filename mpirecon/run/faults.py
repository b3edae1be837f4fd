"""Fault injection for the reliability tests: MPIRECON_INJECT_FAULT makes named chunks fail.

    MPIRECON_INJECT_FAULT=raise:3,7   chunks 3 and 7 raise an error (as a bad chunk would)
    MPIRECON_INJECT_FAULT=exit:5      the process computing chunk 5 dies at once (as a killed
                                      node would: no cleanup, no message to the other ranks)
    MPIRECON_INJECT_FAULT=hang:4      chunk 4 never finishes (for --chunk-timeout)

Read when a chunk starts, so a test sets it for one run only. Not for production use.
"""

from __future__ import annotations

import os
import time

VARIABLE = "MPIRECON_INJECT_FAULT"


class InjectedFault(RuntimeError):
    pass


def inject(chunk_id: int) -> None:
    spec = os.environ.get(VARIABLE, "")
    if not spec:
        return
    kind, _, ids = spec.partition(":")
    if str(chunk_id) not in ids.split(","):
        return
    if kind == "exit":
        os._exit(137)  # like SIGKILL: nothing flushed, nothing said
    if kind == "hang":
        time.sleep(86400)
    if kind == "raise":
        raise InjectedFault(f"fault injected into chunk {chunk_id} ({VARIABLE}={spec})")
