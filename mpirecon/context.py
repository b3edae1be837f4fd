"""One run's shared facts, built once when the plan is known and passed to every stage instead
of a dozen loose values: the communicator (duplicated from the caller's), the store's metadata
(its extent narrowed to --bbox), the configuration, the threads each rank uses, the run's
geometry (geometry/run.py), when the run started and this rank's timeline
(parallel/timeline.py: the report's timeline counts from the start), and the run's record
(RunRecord: what the report says the run resolved to, written by the stages as they learn it
and serialised once, by the report).

A layer of its own, above the store (whose metadata it holds) and below the stages that take
it (the solver's, the run's), so that every field has its real type."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING

from .config import ReconstructionConfig
from .geometry.run import RunGeometry
from .parallel.timeline import Timeline
from .store.format import StoreMeta

if TYPE_CHECKING:  # mpi4py is imported only where MPI starts
    from mpi4py import MPI


@dataclass
class RunRecord:
    """What a run resolved to, for the report's ``resolved``: each field set by the stage that
    learns it (the inputs' check, the plan, the stages, the solve) and serialised once
    (``as_dict``). Optional figures that a run never learnt are left out of the report."""

    geometry: RunGeometry | None = None  # the plan's lattice, spacings, grid lines
    threads_per_rank: int | None = None
    extent_xy: list | None = None        # the run's x-y extent (the store's, --bbox narrowed)
    memory_per_rank: float | None = None  # bytes the plan held each rank to (None: no limit)
    density_threshold: float | None = None  # the one Poisson density threshold agreed
    # left out of the report where None:
    store: dict | None = None            # point files ingested or reused (StoreReady.record)
    fault_injection: str | None = None  # the test suite's hook, where it is set (run/faults)
    predicted: dict | None = None        # rank 0: each chunk's predicted cost, by chunk id
    predicted_rank_peaks: list | None = None
    predicted_solve: dict | None = None  # the distributed solve's layout and processes
    solver: dict | None = None           # what --solver resolved to, and any fall back
    distributed_solve: dict | None = None  # the solve's own figures (poissonrecon/solve.py)
    surfaces_wait: str | None = None     # where the distributed solve's cuts waited
    finished_meshes_wait: str | None = None
    heights: dict | None = None          # how the 3D Tiles' heights went to the ellipsoid

    ALWAYS = ("threads_per_rank", "extent_xy", "memory_per_rank", "density_threshold")

    def as_dict(self) -> dict:
        out = self.geometry.resolved() if self.geometry is not None else {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "geometry" and (value is not None or f.name in self.ALWAYS):
                out[f.name] = value
        return out


@dataclass(frozen=True)
class RunContext:
    comm: MPI.Comm
    meta: StoreMeta
    config: ReconstructionConfig
    threads: int
    geometry: RunGeometry
    started: float                # time.perf_counter() at the run's start
    timeline: Timeline            # this rank's stages
    record: RunRecord = field(default_factory=RunRecord)  # what the run resolved to

    @property
    def rank(self) -> int:
        return self.comm.Get_rank()

    @property
    def size(self) -> int:
        return self.comm.Get_size()
