"""One run's shared facts, built once when the plan is known and passed to every stage instead
of a dozen loose values: the communicator (duplicated from the caller's), the store's metadata
(its extent narrowed to --bbox), the configuration, the threads each rank uses, the run's
geometry (geometry/run.py), when the run started and this rank's timeline (run/timeline.py:
the report's timeline counts from the start)."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import ReconstructionConfig
from ..geometry.run import RunGeometry


@dataclass(frozen=True)
class RunContext:
    comm: object
    meta: object                  # store.format.StoreMeta
    config: ReconstructionConfig
    threads: int
    geometry: RunGeometry
    started: float                # time.perf_counter() at the run's start
    timeline: object              # run.timeline.Timeline: this rank's stages

    @property
    def rank(self) -> int:
        return self.comm.Get_rank()

    @property
    def size(self) -> int:
        return self.comm.Get_size()
