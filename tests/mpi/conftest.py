import shutil
import tempfile

import pytest


@pytest.fixture
def comm():
    from mpi4py import MPI

    return MPI.COMM_WORLD


@pytest.fixture
def shared_dir(comm):
    """One temporary folder that every rank sees (rank 0 makes it, and removes it after)."""
    path = tempfile.mkdtemp(prefix="mpirecon-mpi-") if comm.rank == 0 else None
    path = comm.bcast(path, root=0)
    yield path
    comm.Barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)
