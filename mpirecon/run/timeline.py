"""Where a run's time goes: each rank's stages as spans of seconds since the run started
(ctx.started), gathered into the report's ``timeline`` (rank, stage, start, end), the
distributed solve's own phases among them (poissonrecon/phases.py reads them from the solver's
logs). ``mpirecon report`` sums it per stage and ``mpirecon report --plot`` draws it."""

from __future__ import annotations

import time
from contextlib import contextmanager


class Timeline:
    """One rank's spans, in the order they ended."""

    def __init__(self, started: float):
        self.started = started  # time.perf_counter() at the run's start
        self.spans: list[tuple[str, float, float]] = []

    def now(self) -> float:
        return time.perf_counter() - self.started

    @contextmanager
    def stage(self, name: str):
        """The span of the ``with`` block, kept whether it ends or raises."""
        start = self.now()
        try:
            yield
        finally:
            self.spans.append((name, start, self.now()))

    def add(self, name: str, start: float, end: float) -> None:
        self.spans.append((name, start, end))

    def rows(self, rank: int) -> list[dict]:
        return [{"rank": rank, "stage": name, "start": round(start, 3), "end": round(end, 3)}
                for name, start, end in self.spans]


def stage_seconds(rows: list[dict]) -> dict[str, tuple[float, float]]:
    """Per stage, in the order stages first appear: (the most seconds any rank spent in it,
    the sum over ranks), from a report's timeline rows."""
    per_rank: dict[str, dict[int, float]] = {}
    for row in rows:
        ranks = per_rank.setdefault(row["stage"], {})
        ranks[row["rank"]] = ranks.get(row["rank"], 0.0) + row["end"] - row["start"]
    return {stage: (max(ranks.values()), sum(ranks.values()))
            for stage, ranks in per_rank.items()}
