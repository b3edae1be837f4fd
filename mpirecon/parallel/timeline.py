"""Where a run's time goes: each rank's stages as spans of seconds since the run started
(ctx.started), gathered into the report's ``timeline`` (rank, stage, start, end, and for the
rank's own stages its memory high-water mark as the stage ended: peak_rss_bytes), the
distributed solve's own phases among them (poissonrecon/phases.py reads them from the solver's
logs). ``mpirecon report`` sums it per stage and ``mpirecon report --plot`` draws it."""

from __future__ import annotations

import time
from contextlib import contextmanager

from .node import peak_rss_bytes


class Timeline:
    """One rank's spans, in the order they ended."""

    def __init__(self, started: float):
        self.started = started  # time.perf_counter() at the run's start
        self.spans: list[tuple[str, float, float]] = []
        # the rank's memory high-water mark as each of its own stages ended (bytes): the stage
        # where it rises is where the rank's peak came from (the solver's phases have none)
        self.peaks: dict[int, int] = {}

    def now(self) -> float:
        return time.perf_counter() - self.started

    @contextmanager
    def stage(self, name: str):
        """The span of the ``with`` block, kept whether it ends or raises."""
        start = self.now()
        try:
            yield
        finally:
            self.peaks[len(self.spans)] = peak_rss_bytes()
            self.spans.append((name, start, self.now()))

    def add(self, name: str, start: float, end: float) -> None:
        self.spans.append((name, start, end))

    def rows(self, rank: int) -> list[dict]:
        rows = [{"rank": rank, "stage": name, "start": round(start, 3), "end": round(end, 3)}
                for name, start, end in self.spans]
        for i, peak in self.peaks.items():
            rows[i]["peak_rss_bytes"] = peak
        return rows


def stage_seconds(rows: list[dict]) -> dict[str, tuple[float, float]]:
    """Per stage, in the order stages first appear: (the most seconds any rank spent in it,
    the sum over ranks), from a report's timeline rows."""
    per_rank: dict[str, dict[int, float]] = {}
    for row in rows:
        ranks = per_rank.setdefault(row["stage"], {})
        ranks[row["rank"]] = ranks.get(row["rank"], 0.0) + row["end"] - row["start"]
    return {stage: (max(ranks.values()), sum(ranks.values()))
            for stage, ranks in per_rank.items()}
