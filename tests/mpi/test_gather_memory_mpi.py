"""Rank 0's memory while it writes the merged mesh grows with the largest chunk, not the total."""

import os
import tracemalloc

import numpy as np
import pytest
from mpi4py import MPI

from mpirecon.assemble import plan_layout
from mpirecon.gather import write_merged_ply
from mpirecon.mesh import Mesh, read_mesh


def chunk_mesh(cid: int, n: int = 60_000) -> Mesh:
    rng = np.random.default_rng(cid)
    vertices = rng.uniform(0, 1, (n, 3)) + [cid, 0.0, 0.0]
    triangles = rng.integers(0, n, (2 * n, 3))
    return Mesh(vertices, triangles)


def layout_shift(cid: int, n: int = 60_000) -> int:
    """Global index of chunk cid's first vertex: the chunks come in id order, all of size n."""
    return cid * n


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
    sizes = comm.gather({cid: (m.n_vertices, m.n_triangles) for cid, m in mine.items()}, root=0)
    layout = (plan_layout({c: n for part in sizes for c, n in part.items()}, {}, [])
              if comm.rank == 0 else None)
    parts = {cid: Mesh(m.vertices, m.triangles + layout_shift(cid)) for cid, m in mine.items()}
    del mine
    tracemalloc.start()  # numpy reports its buffers to tracemalloc
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    write_merged_ply(comm, out, parts, layout, with_colours=False, with_normals=False)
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
                                      ref.triangles + layout_shift(5))
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("parallel_io", [True, False])
def test_hdf5_mesh_equals_ply(comm, shared_dir, monkeypatch, parallel_io):
    """The HDF5 mesh (each rank writing its rows through MPI-IO, or rank 0 receiving them when
    h5py has no MPI) holds exactly what the PLY holds, strips included."""
    import mpirecon.mesh_h5 as mesh_h5

    if not parallel_io:
        monkeypatch.setattr(mesh_h5, "mpio_available", lambda: False)
    n, n_chunks = 500, 6
    mine = {cid: chunk_mesh(cid, n) for cid in range(n_chunks) if cid % comm.size == comm.rank}
    for m in mine.values():
        m.normals = np.tile(np.float32([0, 0, 1]), (n, 1))
    sizes = comm.gather({cid: (m.n_vertices, m.n_triangles) for cid, m in mine.items()}, root=0)
    strips = [((0, 1), (1, 2), (2, 3)), ((3, 0), (4, 0), (5, 5))]
    layout = (plan_layout({c: k for part in sizes for c, k in part.items()}, {}, strips)
              if comm.rank == 0 else None)
    parts = {cid: Mesh(m.vertices, m.triangles + cid * n, None, m.normals)
             for cid, m in mine.items()}
    ply = os.path.join(shared_dir, f"m-{parallel_io}.ply")
    h5 = os.path.join(shared_dir, f"m-{parallel_io}.h5")
    write_merged_ply(comm, ply, parts, layout, with_colours=False)
    mesh_h5.write_merged_h5(comm, h5, parts, layout, False, {"crs": "test"})
    if comm.rank == 0:
        a, b = read_mesh(ply), read_mesh(h5)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.triangles, b.triangles)
        np.testing.assert_array_equal(a.normals, b.normals)
        np.testing.assert_array_equal(b.triangles[-2:], [[1, n + 2, 2 * n + 3], [3 * n, 4 * n,
                                                                                 5 * n + 5]])
        assert not [f for f in os.listdir(shared_dir) if ".tmp-" in f]
    comm.Barrier()
