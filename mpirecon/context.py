"""One run's shared facts, built once when the plan is known and passed to every stage instead
of a dozen loose values: the communicator (duplicated from the caller's), the store's metadata
(its extent narrowed to --bbox), the configuration, the threads each rank uses, the run's
geometry (geometry/run.py), when the run started and this rank's timeline
(parallel/timeline.py: the report's timeline counts from the start).

A layer of its own, above the store (whose metadata it holds) and below the stages that take
it (the solver's, the run's), so that every field has its real type."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from .config import ReconstructionConfig
from .geometry.run import RunGeometry
from .parallel.timeline import Timeline
from .store.format import StoreMeta

if TYPE_CHECKING:  # mpi4py is imported only where MPI starts
    from mpi4py import MPI


@dataclass(frozen=True)
class RunContext:
    comm: MPI.Comm
    meta: StoreMeta
    config: ReconstructionConfig
    threads: int
    geometry: RunGeometry
    started: float                # time.perf_counter() at the run's start
    timeline: Timeline            # this rank's stages

    @property
    def rank(self) -> int:
        return self.comm.Get_rank()

    @property
    def size(self) -> int:
        return self.comm.Get_size()
