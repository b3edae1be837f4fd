"""What an ingest says while it runs: every rank, for each pass over its files, the share of
its points done, its rate and the time it has left, at most every PROGRESS_SECONDS (and once
at the end of the pass). A billion points take minutes per pass; without it the log is
silent between the first file read and the store's last word."""

from __future__ import annotations

import logging
import os
import time

log = logging.getLogger("mpirecon.store.ingest")

PROGRESS_SECONDS = float(os.environ.get("MPIRECON_PROGRESS_SECONDS", "10"))


class PassProgress:
    """Counts one pass's points on one rank and logs as it goes; ``steps``: how many times the
    pass handles each point (counted each time)."""

    def __init__(self, rank: int, what: str, points: int, steps: int = 1):
        self.rank, self.what, self.points = rank, what, points
        self.total = points * steps
        self.done = 0
        self.start = self.said = time.perf_counter()

    def add(self, points: int) -> None:
        self.done += points
        now = time.perf_counter()
        if now - self.said >= PROGRESS_SECONDS and self.done < self.total:
            self.said = now
            self._say(now, "")

    def finish(self) -> None:
        self._say(time.perf_counter(), " (done)")

    def _say(self, now: float, end: str) -> None:
        seconds = max(now - self.start, 1e-9)
        rate = self.done / seconds  # point steps per second
        left = (self.total - self.done) / rate if rate > 0 else 0.0
        share = 100.0 * self.done / self.total if self.total else 100.0
        log.info("rank %d: %s: %.0f%% of its %d points, %.0f s so far, %.0f s left%s",
                 self.rank, self.what, share, self.points, seconds, left, end)
