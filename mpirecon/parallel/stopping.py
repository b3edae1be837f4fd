"""Being told to stop (SIGTERM from mpirun, the scheduler's time limit, scancel, bkill; or
SIGINT), on every rank.

The command line installs ``on_signal`` (cli/common.py); an application that embeds mpirecon
keeps its own handlers. The signal raises Terminated in the main thread at once, so that the
run unwinds through its cleanups, except inside ``agreed()`` blocks: there the ranks wait in
collectives, and a rank that left one alone would leave the others waiting in it for ever. In
such a block the signal is only noted; the block's loop sends ``requested()`` with the state it
agrees on, and every rank raises Terminated at the same point (``raise_if_requested``).
"""

from __future__ import annotations

import signal
from contextlib import contextmanager

from ..errors import Terminated

SIGNALS = (signal.SIGTERM, signal.SIGINT)

_requested: int | None = None  # the signal received, once
_agreeing = 0                  # inside this many agreed() blocks


def on_signal(signum, _frame) -> None:
    global _requested
    if _requested is not None:
        return  # once: the cleanups are not cut short by a second signal
    _requested = signum
    if not _agreeing:
        raise Terminated(signum)


def install() -> None:
    for signum in SIGNALS:
        signal.signal(signum, on_signal)


def requested() -> int | None:
    """The stop signal this rank received, or None."""
    return _requested


@contextmanager
def agreed():
    """Within the block a stop signal is only noted (see the module's docstring)."""
    global _agreeing
    _agreeing += 1
    try:
        yield
    finally:
        _agreeing -= 1
        # noted after the block's last agreement, or while it failed (a scheduler's SIGTERM
        # reaches the solver's processes too, whose deaths end the block first): the stop
        # wins over the block's own error, which would start a fallback
        if _requested is not None and not _agreeing:
            raise Terminated(_requested)


def raise_if_requested(signals) -> None:
    """After the ranks have gathered ``requested()`` (``signals``, one per rank): every rank
    raises Terminated when any was told to stop."""
    told = [s for s in signals if s is not None]
    if told:
        raise Terminated(told[0])
