import time

import numpy as np
import pytest

from mpirecon.errors import InputError, MpireconError
from mpirecon.parallel import collective
from mpirecon.parallel.collective import on_root, raise_if_any, recv_array, send_array


@pytest.mark.mpi(min_size=2)
def test_error_on_root_is_raised_on_every_rank(comm):
    def fails():
        raise InputError("store.h5: broken")
    with pytest.raises(InputError, match="store.h5: broken"):
        on_root(comm, fails)
    assert on_root(comm, lambda: 41 + comm.rank) == 41  # the root's value, everywhere


@pytest.mark.mpi(min_size=2)
def test_error_on_one_rank_is_raised_on_every_rank(comm):
    local = ValueError("chunk 3 exploded") if comm.rank == comm.size - 1 else None
    with pytest.raises(MpireconError, match="chunk 3 exploded"):
        raise_if_any(comm, local)
    raise_if_any(comm, None)  # no error anywhere: returns on every rank


@pytest.mark.mpi(min_size=2)
def test_a_rank_that_waits_for_the_others_sleeps(comm):
    # the last rank works 1.5 s before the agreement; the others wait in it without spinning
    # (an MPI collective would spin a core each for those 1.5 s)
    cpu, wall = time.process_time(), time.perf_counter()
    if comm.rank == comm.size - 1:
        end = time.perf_counter() + 1.5
        while time.perf_counter() < end:
            pass
    raise_if_any(comm, None)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    if comm.rank != comm.size - 1:
        assert wall >= 1.4 and cpu < 0.3 * wall, (cpu, wall)


@pytest.mark.mpi(min_size=2)
def test_arrays_travel_in_pieces(comm, monkeypatch):
    monkeypatch.setattr(collective, "MAX_MESSAGE_BYTES", 1000)  # force many pieces
    data = np.arange(10_000, dtype=np.float64).reshape(-1, 4) * (comm.rank + 1)
    if comm.rank == 1:
        send_array(comm, data, 0, tag=5)
        send_array(comm, np.zeros((0, 3), np.int64), 0, tag=5)
    elif comm.rank == 0:
        got = recv_array(comm, 1, tag=5)
        np.testing.assert_array_equal(got, np.arange(10_000).reshape(-1, 4) * 2.0)
        assert recv_array(comm, 1, tag=5).shape == (0, 3)
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
def test_quantile_over_ranks_does_not_depend_on_the_split(comm):
    from mpi4py import MPI

    from mpirecon.parallel.collective import allreduce_quantile

    values = np.random.default_rng(3).gamma(2.0, 3.0, 100_000)
    pieces = np.array_split(values, 7)  # rank r holds pieces r, r + size, ... (some none)
    mine = [p for i, p in enumerate(pieces) if i % comm.size == comm.rank]
    spread = allreduce_quantile(comm, mine, 0.02)
    alone = allreduce_quantile(MPI.COMM_SELF, pieces, 0.02)
    assert spread == alone
    width = (values.max() - values.min()) / 2 ** 16
    assert abs(spread - np.quantile(values, 0.02)) <= width
    assert (values < spread).mean() <= 0.02
    assert allreduce_quantile(comm, mine, 0.0) == -np.inf
    assert allreduce_quantile(comm, [np.zeros(0)], 0.1) == -np.inf
