"""Rank 0's memory while it writes the merged mesh grows with the largest chunk, not the total."""

import os
import tracemalloc

import numpy as np
import pytest
from mpi4py import MPI

from mpirecon.geometry.mesh import Mesh
from mpirecon.merge.layout import plan_layout
from mpirecon.output.ply import write_merged_ply
from mpirecon.output.read import read_mesh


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
    import mpirecon.output.mesh_h5 as mesh_h5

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


def _lazy_parts(comm, directory, n_chunks, n=60_000):
    """This rank's chunks (every size-th), each waiting on disk, made into parts on demand."""
    from mpirecon.geometry.grid import make_grid
    from mpirecon.geometry.mesh import loaded
    from mpirecon.run.held import LazyParts
    from mpirecon.run.workdir import keep_mesh
    from mpirecon.surface.chunk import ChunkResult

    grid = make_grid((0.0, 0.0, float(n_chunks), 1.0), n_chunks, 1, 0.05)
    results = [ChunkResult(grid[cid], keep_mesh(chunk_mesh(cid, n), directory, cid), "done", 0, 0,
                           0.0) for cid in range(n_chunks) if cid % comm.size == comm.rank]

    def make(r):
        mesh = loaded(r.mesh)
        return Mesh(mesh.vertices, mesh.triangles + layout_shift(r.chunk.id, n))

    return results, LazyParts(results, make)


@pytest.mark.mpi(min_size=2)
def test_every_rank_holds_one_chunk_when_they_wait_on_disk(comm, shared_dir):
    """With a work directory the finished meshes wait on disk (held.py): a sender, too, then
    holds one chunk at a time, however many it owns; each file goes once its part is sent."""
    n_chunks = 16
    directory = os.path.join(shared_dir, "merge")
    results, parts = _lazy_parts(comm, directory, n_chunks)
    largest = nbytes(chunk_mesh(0))
    owned = sum(r.mesh.n_vertices * 24 + r.mesh.n_triangles * 24 for r in results)
    sizes = comm.gather({r.chunk.id: (r.mesh.n_vertices, r.mesh.n_triangles) for r in results},
                        root=0)
    layout = (plan_layout({c: n for part in sizes for c, n in part.items()}, {}, [])
              if comm.rank == 0 else None)
    out = os.path.join(shared_dir, "lazy.ply")
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    write_merged_ply(comm, out, parts, layout, with_colours=False, with_normals=False)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    assert owned >= 5 * largest  # this rank owns many chunks ...
    assert peak < 3 * largest, (comm.rank, peak, largest, owned)  # ... and holds one
    assert all(r.mesh is None for r in results)
    comm.Barrier()
    if comm.rank == 0:
        assert not os.listdir(directory)  # every file let go once written
        merged = read_mesh(out)
        ref = chunk_mesh(7)
        np.testing.assert_array_equal(merged.vertices[7 * 60_000:8 * 60_000], ref.vertices)
        np.testing.assert_array_equal(merged.triangles[7 * 120_000:8 * 120_000],
                                      ref.triangles + layout_shift(7))
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
def test_a_part_that_cannot_be_made_fails_the_write_on_every_rank(comm, shared_dir):
    """A damaged waiting file on the last rank: that rank says so instead of sending, rank 0
    stops writing, every rank raises the same error, no mesh appears, nothing hangs."""
    from mpirecon.errors import OutputError

    directory = os.path.join(shared_dir, "broken")
    results, parts = _lazy_parts(comm, directory, 6, n=500)
    if comm.rank == comm.size - 1:
        with open(results[0].mesh.path, "wb") as fh:
            fh.write(b"not a zip file")
    sizes = comm.gather({r.chunk.id: (r.mesh.n_vertices, r.mesh.n_triangles) for r in results},
                        root=0)
    layout = (plan_layout({c: n for part in sizes for c, n in part.items()}, {}, [])
              if comm.rank == 0 else None)
    out = os.path.join(shared_dir, "broken.ply")
    with pytest.raises(OutputError) as caught:
        write_merged_ply(comm, out, parts, layout, with_colours=False, with_normals=False)
    messages = comm.allgather(str(caught.value))
    assert len(set(messages)) == 1 and "unreadable" in messages[0], messages
    assert f"rank {comm.size - 1}" in messages[0]
    assert not os.path.exists(out) and not [f for f in os.listdir(shared_dir) if ".tmp-" in f]
    comm.Barrier()
