"""Helpers that keep every rank on the same branch around collectives.

A failure that only one rank sees (its file, its chunk) is turned into the same exception on
every rank, so no rank is left waiting in a collective that the others never join.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import MpireconError

MAX_MESSAGE_BYTES = 256 * 1024 * 1024  # arrays travel in pieces: no 2 GiB count limit
IDLE_POLL_SECONDS = 0.005  # how often a rank that waits for the others looks again


def _portable(exc: BaseException) -> MpireconError:
    """An exception that pickles and keeps its message; unexpected ones are wrapped."""
    if isinstance(exc, MpireconError):
        return exc
    return MpireconError(f"{type(exc).__name__}: {exc}")


def on_root(comm, fn, root: int = 0, broadcast: bool = True):
    """Run ``fn`` on the root only and return its result everywhere (or, with
    ``broadcast=False``, on the root only, None elsewhere); its error is raised on every rank."""
    result, error = None, None
    if comm.Get_rank() == root:
        try:
            result = fn()
        except Exception as exc:  # noqa: BLE001 - re-raised on every rank below
            error = _portable(exc)
    if broadcast:
        result, error = comm.bcast((result, error), root=root)
    else:
        error = comm.bcast(error, root=root)
    if error is not None:
        raise error
    return result


def wait_for_all(comm) -> None:
    """Collective: a barrier that sleeps while it waits. MPI's own waits spin (Open MPI polls
    unless the node is oversubscribed), so a rank done before the others would take a core
    from those still working on its node, and from their solver processes."""
    if comm.Get_size() == 1:
        return
    request = comm.Ibarrier()
    while not request.Test():
        time.sleep(IDLE_POLL_SECONDS)


def first_error(comm, error):
    """Collective: the lowest rank's error (any picklable value, None for none), on every rank.
    Ranks that arrive early wait asleep (wait_for_all): this is where they wait for the
    slowest rank's chunks."""
    wait_for_all(comm)
    return next((e for e in comm.allgather(error) if e is not None), None)


def raise_if_any(comm, error: BaseException | None) -> None:
    """Collective: if any rank has an error, every rank raises the lowest rank's error."""
    err = first_error(comm, None if error is None else _portable(error))
    if err is not None:
        raise err


def send_array(comm, array: np.ndarray, dest: int, tag: int) -> None:
    """Send a contiguous array in pieces of at most MAX_MESSAGE_BYTES (shape sent first)."""
    array = np.ascontiguousarray(array)
    comm.send((array.shape, array.dtype.str), dest=dest, tag=tag)
    flat = array.reshape(-1).view(np.uint8) if array.size else np.zeros(0, np.uint8)
    for start in range(0, len(flat), MAX_MESSAGE_BYTES):
        comm.Send(flat[start:start + MAX_MESSAGE_BYTES], dest=dest, tag=tag)


def recv_array(comm, source: int, tag: int) -> np.ndarray:
    shape, dtype = comm.recv(source=source, tag=tag)
    out = np.empty(shape, dtype=np.dtype(dtype))
    flat = out.reshape(-1).view(np.uint8) if out.size else np.zeros(0, np.uint8)
    for start in range(0, len(flat), MAX_MESSAGE_BYTES):
        comm.Recv(flat[start:start + MAX_MESSAGE_BYTES], source=source, tag=tag)
    return out


QUANTILE_BINS = 1 << 16


def allreduce_quantile(comm, arrays, q: float, bins: int = QUANTILE_BINS) -> float:
    """Collective: the ``q`` quantile of all ranks' values together (every array of every
    rank), from one histogram of ``bins`` bins between the global minimum and maximum, summed
    across ranks. Returns the lower edge of the bin where the quantile falls, so values below
    it are at most a fraction ``q`` of all; -inf when ``q`` is 0 or there are no values. Counts
    are integers, so the result does not depend on how the values are spread over ranks."""
    from mpi4py import MPI

    arrays = [np.asarray(a, dtype=np.float64) for a in arrays if len(a)]
    lo = min((float(a.min()) for a in arrays), default=np.inf)
    hi = max((float(a.max()) for a in arrays), default=-np.inf)
    lo = comm.allreduce(lo, op=MPI.MIN)
    hi = comm.allreduce(hi, op=MPI.MAX)
    if q <= 0 or not np.isfinite(lo):
        return -np.inf
    if hi == lo:
        return lo
    local = np.zeros(bins, dtype=np.int64)
    for a in arrays:
        local += np.histogram(a, bins=bins, range=(lo, hi))[0]
    total = np.empty_like(local)
    comm.Allreduce(local, total, op=MPI.SUM)
    cdf = np.cumsum(total)
    k = int(np.searchsorted(cdf, q * cdf[-1], side="right"))
    return lo + k * (hi - lo) / bins
