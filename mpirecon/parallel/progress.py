"""Progress of a run, as chunks finish on any rank: rank 0 prints chunks done out of all,
points per second and the time left.

Every rank tells rank 0 each time it finishes a chunk (a small non-blocking message on the
run's own communicator) and, at the end of its chunks, that it has no more. Rank 0 reads what
has arrived between its own chunks, then waits for every rank's last word before the run goes
on, printing as messages come: so the log shows progress from all ranks, and no message is
left in flight when the next collective starts.
"""

from __future__ import annotations

import logging
import time

from . import stopping

log = logging.getLogger(__name__)

TAG_PROGRESS = 21


class Progress:
    def __init__(self, comm, total_chunks: int):
        self.comm = comm
        self.total = total_chunks
        self.done = 0
        self.points = 0
        self.start = time.perf_counter()
        self.requests = []
        self.ended = 0  # ranks whose last word rank 0 has already read

    def chunk_done(self, points: int) -> None:
        if self.comm.Get_rank() == 0:
            self._record(points)
            self._poll()
        else:
            self.requests.append(self.comm.isend(points, dest=0, tag=TAG_PROGRESS))

    def finish(self) -> None:
        """Every rank, after its last chunk, before the next collective (not when told to
        stop: the other ranks may be gone, and nothing would come)."""
        from mpi4py import MPI

        if stopping.requested() is not None:
            return

        if self.comm.Get_rank() != 0:
            self.requests.append(self.comm.isend(None, dest=0, tag=TAG_PROGRESS))
            MPI.Request.Waitall(self.requests)
            self.requests = []
            return
        waiting = self.comm.Get_size() - 1 - self.ended
        while waiting:
            message = self.comm.recv(source=MPI.ANY_SOURCE, tag=TAG_PROGRESS)
            if message is None:
                waiting -= 1
            else:
                self._record(message)

    def _poll(self) -> None:
        from mpi4py import MPI

        while self.comm.iprobe(source=MPI.ANY_SOURCE, tag=TAG_PROGRESS):
            message = self.comm.recv(source=MPI.ANY_SOURCE, tag=TAG_PROGRESS)
            if message is None:  # a rank finished all its chunks
                self.ended += 1
            else:
                self._record(message)

    def _record(self, points: int) -> None:
        self.done += 1
        self.points += points
        elapsed = max(time.perf_counter() - self.start, 1e-9)
        left = elapsed / self.done * (self.total - self.done)
        log.info("progress: %d/%d chunks, %.0f points/s, about %.0f s left", self.done,
                 self.total, self.points / elapsed, left)
