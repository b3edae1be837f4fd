"""Rank 0's memory while it writes the merged mesh grows with the largest chunk, not the total."""

import os
import tracemalloc

import numpy as np
import pytest
from mpi4py import MPI

from mpirecon.gather import write_merged_ply
from mpirecon.mesh import Mesh, read_mesh


def chunk_mesh(cid: int, n: int = 60_000) -> Mesh:
    rng = np.random.default_rng(cid)
    vertices = rng.uniform(0, 1, (n, 3)) + [cid, 0.0, 0.0]
    triangles = rng.integers(0, n, (2 * n, 3))
    return Mesh(vertices, triangles)


def nbytes(mesh: Mesh) -> int:
    return mesh.vertices.nbytes + mesh.triangles.nbytes


@pytest.mark.mpi(min_size=2)
def test_rank0_holds_one_remote_chunk_at_a_time(comm, shared_dir):
    n_chunks = 16
    mine = {cid: chunk_mesh(cid) for cid in range(n_chunks) if cid % comm.size == comm.rank}
    remote_total = comm.reduce(sum(nbytes(m) for m in mine.values()) if comm.rank else 0,
                               root=0)
    largest = comm.allreduce(max(nbytes(m) for m in mine.values()), op=MPI.MAX)
    out = os.path.join(shared_dir, "merged.ply")
    tracemalloc.start()  # numpy reports its buffers to tracemalloc
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    write_merged_ply(comm, out, mine, with_colours=False)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    if comm.rank == 0:
        assert remote_total > 6 * largest  # the other ranks hold many chunks ...
        assert peak < 3 * largest, (peak, largest, remote_total)  # ... rank 0 one at a time
        merged = read_mesh(out)
        assert merged.n_vertices == 16 * 60_000 and merged.n_triangles == 16 * 120_000
        # chunk order and index shifts: chunk 5's triangles point into chunk 5's vertices
        ref = chunk_mesh(5)
        np.testing.assert_array_equal(merged.triangles[5 * 120_000:6 * 120_000],
                                      ref.triangles + 5 * 60_000)
    comm.Barrier()
