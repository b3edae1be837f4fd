"""mpirecon inside another MPI code: on a sub-communicator while the rest of the world does its
own collectives, and on COMM_SELF on every rank with different inputs at once."""

import os

import pytest
from mpi4py import MPI
from test_pipeline_mpi import terrain_store

from mpirecon import ReconstructionConfig, reconstruct
from mpirecon.config import PoissonConfig
from mpirecon.errors import InputError
from mpirecon.output.read import read_mesh


def config(grid=(2, 1)):
    return ReconstructionConfig(grid=grid, threads=1, poisson=PoissonConfig(depth=6))


@pytest.mark.mpi(min_size=2)
def test_half_the_world_reconstructs_while_the_other_half_computes(comm, shared_dir):
    path = terrain_store(comm, shared_dir)
    colour = 0 if comm.rank < (comm.size + 1) // 2 else 1
    half = comm.Split(colour, comm.rank)
    out = os.path.join(shared_dir, "half.ply")
    if colour == 0:
        report = reconstruct(path, out, config(), half)
        assert report["ranks_used"] == half.size
        result = report["totals"]["triangles"]
    else:  # the other code's own collectives, on its own communicator, meanwhile
        total = 0.0
        for i in range(200):
            total = half.allreduce(total + i, op=MPI.SUM)
        result = total
    half.Free()
    results = comm.allgather((colour, result))
    assert {c for c, _ in results} == ({0, 1} if comm.size > 1 else {0})
    comm.Barrier()
    if comm.rank == 0:
        assert read_mesh(out).n_triangles == results[0][1]
    # the caller's communicator is untouched: a collective on it still matches up
    assert comm.allreduce(1) == comm.size


@pytest.mark.mpi(min_size=2)
def test_every_rank_alone_on_comm_self_with_its_own_input(comm, shared_dir):
    path = terrain_store(comm, shared_dir)
    out = os.path.join(shared_dir, f"self-{comm.rank}.ply")
    grid = (1 + comm.rank % 3, 1)  # different work on every rank
    report = reconstruct(path, out, config(grid), MPI.COMM_SELF)
    assert report["ranks_used"] == 1 and len(report["chunks"]) == grid[0]
    assert read_mesh(out).n_triangles == report["totals"]["triangles"] > 1000
    if comm.size >= 2:  # ranks 0 and 1 meshed different grids at the same time
        counts = comm.allgather(report["totals"]["triangles"])
        assert counts[0] != counts[1]


@pytest.mark.mpi(min_size=2)
def test_a_failure_on_a_sub_communicator_raises_on_its_ranks_only(comm, shared_dir):
    colour = comm.rank % 2
    half = comm.Split(colour, comm.rank)
    try:
        if colour == 0:
            with pytest.raises(InputError):
                reconstruct(os.path.join(shared_dir, "missing.h5"),
                            os.path.join(shared_dir, "x.ply"), config(), half)
        else:
            assert half.allreduce(1) == half.size
    finally:
        half.Free()
    assert comm.allreduce(1) == comm.size
