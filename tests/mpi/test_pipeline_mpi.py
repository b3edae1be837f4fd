import os

import numpy as np
import pytest

from mpirecon.config import PoissonConfig, ReconstructionConfig
from mpirecon.errors import ChunkError
from mpirecon.geometry.grid import make_grid
from mpirecon.output.read import read_mesh
from mpirecon.run import pipeline, stages
from mpirecon.store.format import read_meta
from mpirecon.store.ingest import ingest
from mpirecon.store.reader import StoreReader

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def terrain_store(comm, folder, n=30_000):
    """A bumpy 60 m x 40 m terrain with a box 'building', written by rank 0."""
    path = os.path.join(folder, "terrain.h5")
    if comm.rank == 0:
        rng = np.random.default_rng(7)
        x, y = rng.uniform(0, 60, n), rng.uniform(0, 40, n)
        z = 0.5 * np.sin(x / 7) + 0.3 * np.cos(y / 5)
        z[(np.abs(x - 30) < 6) & (np.abs(y - 20) < 5)] += 8.0
        np.save(os.path.join(folder, "terrain.npy"), np.column_stack([x + 500000, y + 5e6, z]))
        ingest([os.path.join(folder, "terrain.npy")], path)
    comm.Barrier()
    return path


def config(grid=(3, 1), depth=7, solver="auto", slabs=None, **kw):
    return ReconstructionConfig(grid=grid, threads=1,
                                poisson=PoissonConfig(depth=depth, solver=solver, slabs=slabs),
                                **kw)


@pytest.mark.mpi(min_size=2)
def test_reads_through_mpio_partition_the_store(comm, shared_dir):
    path = terrain_store(comm, shared_dir)
    meta = read_meta(path)
    chunks = make_grid(meta.bbox_xy, 2, 2, 0.05)
    with StoreReader(meta, comm) as reader:
        mine = sum(len(reader.read_box(c.core)) for c in chunks if c.id % comm.size == comm.rank)
    assert comm.allreduce(mine) == meta.point_count


@pytest.mark.mpi(min_size=2)
def test_world_run_equals_a_run_on_comm_self(comm, shared_dir):
    from mpi4py import MPI

    path = terrain_store(comm, shared_dir)
    world_out = os.path.join(shared_dir, "world.ply")
    # the distributed solve (the default), with 3 slabs: every communicator makes the same
    # mesh (the slabs never follow the ranks)
    report = pipeline.reconstruct(path, world_out, config(slabs=3), comm,
                                  report_path=os.path.join(shared_dir, "world.json"))
    # the report comes back on every rank, the same everywhere
    triangles = report["totals"]["triangles"]
    assert comm.allgather(triangles) == [triangles] * comm.size
    assert report["totals"]["chunks"] == 3 and report["ranks_used"] == comm.size
    # every rank alone (COMM_SELF), its own output: the same bytes as the world's
    self_out = os.path.join(shared_dir, f"self-{comm.rank}.ply")
    pipeline.reconstruct(path, self_out, config(slabs=3), MPI.COMM_SELF)
    with open(world_out, "rb") as a, open(self_out, "rb") as b:
        same = a.read() == b.read()
    assert all(comm.allgather(same))
    mesh = read_mesh(world_out)
    assert mesh.n_triangles > 10_000 and mesh.triangles.max() < mesh.n_vertices


@pytest.mark.mpi(min_size=2)
def test_a_chunk_failing_on_one_rank_fails_every_rank_cleanly(comm, shared_dir, monkeypatch):
    path = terrain_store(comm, shared_dir)
    if comm.rank == comm.size - 1:
        def broken(chunk, *a, **k):
            raise RuntimeError("injected failure")
        monkeypatch.setattr(stages, "surface_chunk", broken)
    out = os.path.join(shared_dir, "failed.ply")
    with pytest.raises(ChunkError, match="injected failure"):
        # a chunk fails on its own only where the chunks are solved one by one
        pipeline.reconstruct(path, out, config(solver="open3d", on_chunk_error="fail"), comm)
    comm.Barrier()
    assert not os.path.exists(out)
    assert not [f for f in os.listdir(shared_dir) if ".tmp-" in f]


@pytest.mark.mpi(min_size=2)
def test_a_chunk_that_cannot_be_meshed_is_left_out_and_the_others_are_written(
        comm, shared_dir, monkeypatch):
    path = terrain_store(comm, shared_dir)
    real = stages.surface_chunk

    def broken_on_chunk_1(chunk, *a, **k):
        if chunk.id == 1:
            raise RuntimeError("injected failure")
        return real(chunk, *a, **k)

    monkeypatch.setattr(stages, "surface_chunk", broken_on_chunk_1)
    out = os.path.join(shared_dir, "partial.ply")
    report = pipeline.reconstruct(path, out, config(solver="open3d"), comm)  # "skip"
    status = {c["id"]: c["status"] for c in report["chunks"]}
    assert status == {0: "done", 1: "failed", 2: "done"}
    assert "injected failure" in report["chunks"][1]["message"]
    assert report["totals"]["chunks_failed"] == 1
    comm.Barrier()
    with open(out, "rb") as fh:
        header = fh.read(400)
    assert b"comment mpirecon INCOMPLETE: chunks 1 failed" in header
    mesh = read_mesh(out)
    cx = mesh.vertices[:, 0] - 500000
    assert mesh.n_triangles > 1000 and not ((cx > 21) & (cx < 39)).any()  # chunk 1: 20..40 m


@pytest.mark.mpi(min_size=2)
def test_more_ranks_than_chunks(comm, shared_dir):
    path = terrain_store(comm, shared_dir)
    out = os.path.join(shared_dir, "one.ply")
    report = pipeline.reconstruct(path, out, config(grid=(1, 1), depth=6), comm)
    assert report["totals"]["chunks"] == 1 and report["totals"]["triangles"] > 1000
    idle = [r for r in report["ranks"] if not r["chunks"]]
    assert len(idle) == comm.size - 1


@pytest.mark.mpi(min_size=2)
def test_montpellier_on_the_world(comm, shared_dir):
    """The example data in-process on every rank: a mesh close to the points."""
    from mpirecon.geometry.distance import point_to_mesh_distances

    tiles = sorted(os.path.join(REPO, "examples", "data", "montpellier", f)
                   for f in os.listdir(os.path.join(REPO, "examples", "data", "montpellier"))
                   if f.endswith(".laz"))
    store = os.path.join(shared_dir, "montpellier.h5")
    if comm.rank == 0:
        ingest(tiles, store)
    comm.Barrier()
    out = os.path.join(shared_dir, "montpellier.ply")
    report = pipeline.reconstruct(store, out, config(grid=(2, 1), depth=8), comm)
    assert report["totals"]["points"] == 405_937
    mesh = read_mesh(out)
    meta = read_meta(store)
    with StoreReader(meta, comm) as reader:  # each rank checks its own half of the points
        chunk = make_grid(meta.bbox_xy, comm.size, 1, 0.0)[comm.rank]
        points = reader.read_box(chunk.core).xyz[::10]
    d = point_to_mesh_distances(mesh, points)
    mean = comm.allreduce(d.sum()) / comm.allreduce(len(d))
    assert mean < 0.25


@pytest.mark.mpi(min_size=2)
def test_without_mpi_h5py_each_rank_reads_on_its_own(comm, shared_dir, monkeypatch, caplog):
    import mpirecon.store.reader

    path = terrain_store(comm, shared_dir)
    with_mpio = os.path.join(shared_dir, "mpio.ply")
    pipeline.reconstruct(path, with_mpio, config(), comm)
    # what the reader opens the store with, and what the pipeline warns about
    monkeypatch.setattr(mpirecon.store.reader, "mpio_available", lambda: False)
    monkeypatch.setattr(pipeline, "mpio_available", lambda: False)
    monkeypatch.setattr(pipeline, "_warned_no_mpi_h5py", False)
    serial = os.path.join(shared_dir, "serial.ply")
    with caplog.at_level("WARNING", logger="mpirecon"):
        pipeline.reconstruct(path, serial, config(), comm)
        pipeline.reconstruct(path, serial, config(), comm)
    warnings = [r for r in caplog.records if "without MPI" in r.getMessage()]
    assert len(warnings) == (1 if comm.rank == 0 else 0)
    with open(with_mpio, "rb") as a, open(serial, "rb") as b:
        assert a.read() == b.read()
