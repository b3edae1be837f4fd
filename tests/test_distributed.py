"""--solver distributed without the solver: chunks cut from one shared mesh, written as the
solver's slab files, and merged on their shared vertices (synthetic meshes), the solver's log
lines, the slab layout, finding the programs, and the configurations refused."""

import os

import numpy as np
import pytest
from slabfiles import write_slabs
from test_mesh import grid_mesh
from test_seams import sphere

from mpirecon.config import MAX_SLABS, PoissonConfig, ReconstructionConfig
from mpirecon.errors import ConfigError
from mpirecon.geometry.grid import make_grid
from mpirecon.geometry.mesh import Mesh, drop_vertices
from mpirecon.geometry.topology import edge_manifold, edge_use_counts
from mpirecon.merge.layout import finalize_part, plan_layout
from mpirecon.merge.weld import shared_vertex_reps
from mpirecon.poissonrecon.cut import cut_boxes, cut_mesh, finish_shared
from mpirecon.poissonrecon.programs import (
    PATCH_LEVEL,
    POINT_DTYPE,
    find_programs,
    points_header,
    server_address,
    slab_ranges,
    slab_starts,
    write_points_ply,
)
from mpirecon.poissonrecon.slabmesh import read_slab_header, slab_path
from mpirecon.poissonrecon.slabs import (
    MAX_PARTITION_DEPTH,
    MAX_PARTITION_FILES,
    PARTITION_DEPTH,
    PARTITIONS_PER_SLAB,
    anchor_records,
    clients_of_rank,
    most_slabs_for_files,
    open_files_needed,
    partition_files,
    point_offsets,
    slab_axis,
    slab_extents,
    slab_layout,
    solver_lattice,
    spanned_partitions,
)
from mpirecon.poissonrecon.solve import choose_solver
from mpirecon.surface.chunk import ChunkSurface


def chunk_surfaces(mesh, densities, chunks, tmp_path, slabs=3):
    """What distributed_surfaces makes of a shared mesh: the mesh written as ``slabs`` slab
    files along x, each chunk's padded-box cut read back from them."""
    x0, x1 = mesh.vertices[:, 0].min(), mesh.vertices[:, 0].max()
    boundaries = np.linspace(x0, x1, slabs + 1)[1:-1] + 0.013 * (x1 - x0)  # off the chunks'
    prefix, ranges, _ = write_slabs(tmp_path, mesh, densities, boundaries)
    files = [read_slab_header(slab_path(prefix, i)) for i in range(slabs)]
    cuts, _ = cut_boxes(files, ranges, [c.padded for c in chunks], np.zeros(3), 1e-9)
    out = []
    for c, piece in zip(chunks, cuts):
        cut, dens, ids = cut_mesh(piece, np.zeros(3))
        out.append(ChunkSurface(c, cut, dens, np.ones(cut.n_vertices, bool), 0, 0, 0.0, {},
                                ids=ids))
    return out


def merged(results, merge="zip"):
    """The merged mesh as the pipeline lays it out (welds from the shared vertices)."""
    shared = {r.chunk.id: r.shared for r in results}
    reps = shared_vertex_reps(shared) if merge == "zip" else {}
    layout = plan_layout({r.chunk.id: (r.mesh.n_vertices, r.mesh.n_triangles)
                          for r in results}, reps, [])
    parts = [finalize_part(r.mesh, layout.parts[r.chunk.id])
             for r in sorted(results, key=lambda r: r.chunk.id)]
    return Mesh(np.concatenate([p.vertices for p in parts]),
                np.concatenate([p.triangles for p in parts])), len(reps)


def triangle_set(mesh):
    return {tuple(sorted(map(tuple, mesh.vertices[t].round(9).tolist())))
            for t in mesh.triangles}


def open_edges(mesh):
    _, counts = edge_use_counts(mesh.triangles)
    return int((counts == 1).sum())


def test_plane_cut_in_four_merges_back_into_the_same_mesh(tmp_path):
    plane = grid_mesh(n=24, size=12.0)
    densities = np.ones(plane.n_vertices)
    chunks = make_grid((0.0, 0.0, 12.0, 12.0), 2, 2, 0.1)
    results = [finish_shared(s, None, 0.5)
               for s in chunk_surfaces(plane, densities, chunks, tmp_path)]
    assert all(r.mesh.n_triangles > 0 for r in results)
    out, welded = merged(results)
    assert out.n_vertices == plane.n_vertices and welded > 0
    assert triangle_set(out) == triangle_set(plane)
    assert open_edges(out) == open_edges(plane) == 4 * 24   # only the outer border
    # every triangle went to exactly one chunk
    assert sum(r.mesh.n_triangles for r in results) == plane.n_triangles


def test_trimming_before_the_cut_is_the_trimming_of_the_shared_mesh(tmp_path):
    plane = grid_mesh(n=30, size=15.0)
    densities = np.random.default_rng(3).uniform(0, 1, plane.n_vertices)
    chunks = make_grid((0.0, 0.0, 15.0, 15.0), 3, 2, 0.1)
    results = [finish_shared(s, None, 0.3)
               for s in chunk_surfaces(plane, densities, chunks, tmp_path)]
    out, _ = merged(results)
    expect = edge_manifold(drop_vertices(plane, densities >= 0.3))[0]
    assert triangle_set(out) == triangle_set(expect)
    assert open_edges(out) == open_edges(expect)


@pytest.mark.parametrize("where", ["in memory", "on disk"])
def test_cuts_that_wait_hold_only_their_counted_densities_and_finish_alike(where, tmp_path):
    """The distributed path's cuts wait for the agreed threshold (run/waiting.py): their
    counted densities are those in the core box (what the threshold counts); taken back,
    each finishes to the same part as the cut that never waited, and on disk its file is
    gone and nothing else of it stays in memory."""
    from mpirecon.run.waiting import InMemory, OnDisk

    plane = grid_mesh(n=30, size=15.0)
    densities = np.random.default_rng(3).uniform(0, 1, plane.n_vertices)
    chunks = make_grid((0.0, 0.0, 15.0, 15.0), 3, 2, 0.1)
    surfaces = chunk_surfaces(plane, densities, chunks, tmp_path)
    rng = np.random.default_rng(4)
    for s in surfaces:  # what cut_surfaces gives them too
        s.mesh.colors = rng.integers(0, 255, (s.mesh.n_vertices, 3), dtype=np.uint8)
        s.counted = s.chunk.core.contains(s.mesh.vertices[:, 0], s.mesh.vertices[:, 1])
        s.probes, s.ground = s.mesh.vertices[:5].copy(), (s.mesh.vertices[:3, :2].copy(), 7.5)
        s.started = 1.25
    held = str(tmp_path / "held")
    keeper = InMemory() if where == "in memory" else OnDisk(held)
    assert keeper.where == where
    waiting = [keeper.keep(s) for s in surfaces]
    for s, w in zip(surfaces, waiting):
        assert not hasattr(w, "mesh")
        assert np.array_equal(w.counted, s.densities[s.counted])
        assert (w.n_vertices, w.n_triangles) == (s.mesh.n_vertices, s.mesh.n_triangles)
        assert w.summary(0)["triangles"] == s.summary(0)["triangles"]
        back = w.take()
        with pytest.raises(RuntimeError, match="already taken"):
            w.take()
        for name in ("vertices", "triangles", "colors"):
            assert np.array_equal(getattr(back.mesh, name), getattr(s.mesh, name))
        for name in ("densities", "keep", "counted", "ids", "probes"):
            assert np.array_equal(getattr(back, name), getattr(s, name)), name
        assert back.ground[1] == 7.5 and np.array_equal(back.ground[0], s.ground[0])
        assert back.started == 1.25 and back.chunk is s.chunk
        a, b = finish_shared(s, None, 0.3), finish_shared(back, None, 0.3)
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
        assert np.array_equal(a.mesh.triangles, b.mesh.triangles)
        assert all(np.array_equal(x, y) for x, y in zip(a.shared, b.shared))
    if where == "on disk":
        assert os.listdir(held) == []


def test_a_surface_waiting_in_the_work_directory_comes_back_from_it(tmp_path):
    """With a work directory a chunk's surface waits where the run keeps it: only its
    densities in memory, found again by a resumed run the same way."""
    from mpirecon.run.waiting import InWorkDir
    from mpirecon.run.workdir import WorkDir

    plane = grid_mesh(n=12, size=6.0)
    chunk = make_grid((0.0, 0.0, 6.0, 6.0), 1, 1, 0.1)[0]
    densities = np.linspace(0, 1, plane.n_vertices)
    surface = ChunkSurface(chunk, plane, densities, np.ones(plane.n_vertices, bool), 40, 50,
                           2.5, {"depth": 7}, probes=plane.vertices[:4].copy())
    workdir = WorkDir(str(tmp_path / "W"))
    os.makedirs(workdir.chunk_dir)
    workdir.save(surface, "abc", 0)
    keeper = InWorkDir(workdir, "abc", with_colours=False)
    for w in (keeper.keep(surface), keeper.found(chunk)):
        assert np.array_equal(w.counted, densities) and (w.points, w.points_read) == (40, 50)
        assert w.details == {"depth": 7} and w.n_triangles == plane.n_triangles
        back = w.take()
        assert np.array_equal(back.mesh.triangles, plane.triangles)
        assert np.array_equal(back.densities, densities)
        assert np.array_equal(back.probes, surface.probes)
    assert InWorkDir(workdir, "another", False).found(chunk) is None


@pytest.mark.parametrize("overlap", [0.25, 0.05])
def test_sphere_cut_in_two_is_watertight(overlap, tmp_path):
    # 0.05: triangles at the cut reach beyond the padded boxes; the welds still find them
    ball = sphere(20)
    chunks = make_grid((-1.0, -1.0, 1.0, 1.0), 2, 1, overlap)
    results = [finish_shared(s, None, 0.5)
               for s in chunk_surfaces(ball, np.ones(ball.n_vertices), chunks, tmp_path,
                                             slabs=2)]
    out, _ = merged(results)
    _, counts = edge_use_counts(out.triangles)
    assert (counts == 2).all()                       # closed and edge-manifold
    assert out.n_vertices == ball.n_vertices
    if overlap < 0.25:
        return
    # the normals at the cut are taken over both sides: equal in the two chunks
    left, right = results
    on_left = {tuple(v): n for v, n in zip(left.mesh.vertices.round(9).tolist(),
                                           left.mesh.normals.tolist())}
    common = [(on_left[tuple(v)], n) for v, n in zip(right.mesh.vertices.round(9).tolist(),
                                                     right.mesh.normals.tolist())
              if tuple(v) in on_left]
    assert len(common) > 10
    np.testing.assert_allclose([a for a, _ in common], [b for _, b in common])


def test_merge_crop_keeps_the_cut_vertices_apart(tmp_path):
    plane = grid_mesh(n=24, size=12.0)
    chunks = make_grid((0.0, 0.0, 12.0, 12.0), 2, 2, 0.1)
    results = [finish_shared(s, None, 0.5)
               for s in chunk_surfaces(plane, np.ones(plane.n_vertices), chunks,
                                       tmp_path)]
    out, welded = merged(results, merge="crop")
    assert welded == 0 and out.n_vertices > plane.n_vertices
    assert open_edges(out) > open_edges(plane)       # the seed's cracks


def test_shared_vertex_reps_weld_onto_the_lowest_chunk():
    shared = {2: (np.array([0, 5]), np.array([100, 7])),
              0: (np.array([3, 4]), np.array([7, 8])),
              1: (np.array([9]), np.array([7])),
              3: (np.array([1]), np.array([55]))}       # held by nobody else: stays
    reps = shared_vertex_reps(shared)
    assert reps == {(1, 9): (0, 3), (2, 5): (0, 3)}
    assert shared_vertex_reps({}) == {}


def test_solver_cube_is_the_lattice_cube_and_slab_boundaries_follow():
    lattice = solver_lattice((10.0, 20.0, 0.0, 110.0, 70.0, 5.0), 0.25, (0.0, 0.0, 0.0))
    assert lattice.cell == 0.25
    lo = np.array(lattice.corner)
    assert (lo <= [10.0, 20.0, 0.0]).all() and (lo + lattice.side >= [110.0, 70.0, 5.0]).all()
    assert np.allclose(np.round(lo / 0.25), lo / 0.25)          # on the lattice
    anchors = anchor_records(lattice)
    assert anchors["x"].tolist() == [0.0, np.float32(lattice.side)]
    log = ("Connected to process: 1 / 2\nConnected to process: 2 / 2\n"
           "Range[ 0 ]: [ 0 , 13 )\nRange[ 1 ]: [ 13 , 32 )\n"
           "Range[ 0 ]: [ 0 , 17 )\nRange[ 1 ]: [ 9 , 32 )\n")
    assert slab_starts(log) == [13] and slab_ranges(log) == [(0, 13), (13, 32)]
    step = lattice.side / 32
    ranges = slab_ranges(log)
    assert slab_extents(ranges, lattice, 5) == [(lo[0], lo[0] + 13 * step),
                                                 (lo[0] + 13 * step, lo[0] + 32 * step)]
    assert slab_extents(ranges, lattice, 6)[0][1] == lo[0] + 13 * lattice.side / 64
    # slabs along y: the same partitions, from the cube's corner in y
    assert slab_extents(ranges, lattice, 5, axis=1)[1] == (lo[1] + 13 * step, lo[1] + 32 * step)
    assert slab_starts("no partition") == [] and slab_ranges("no partition") == []


def test_server_address_line():
    assert server_address("Running\nServer Address: 10.1.2.3:45678\n") == ("10.1.2.3", 45678)
    assert server_address("Server Address: \n") is None


def test_points_round_trip_through_the_ply_writer(tmp_path):
    xyz = np.random.default_rng(1).uniform(0, 100, (50, 3))
    normals = np.tile([0.0, 0.0, 1.0], (50, 1))
    path = str(tmp_path / "points.ply")
    write_points_ply(path, xyz, normals)
    data = open(path, "rb").read()
    assert data.startswith(points_header(50))
    rows = np.frombuffer(data[len(points_header(50)):], dtype=POINT_DTYPE)
    np.testing.assert_allclose(np.column_stack([rows["x"], rows["y"], rows["z"]]), xyz,
                               rtol=1e-6)
    np.testing.assert_allclose(np.column_stack([rows["nx"], rows["ny"], rows["nz"]]), normals)


def test_the_programs_are_looked_for_in_the_checkouts_build_folder():
    from conftest import REPO

    from mpirecon.poissonrecon.programs import REPO_BUILD

    assert REPO_BUILD == os.path.join(REPO, "build", "poissonrecon")


def test_programs_found_in_the_named_directory_or_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    monkeypatch.setenv("MPIRECON_POISSONRECON", str(tmp_path))
    with pytest.raises(ConfigError, match="build_poissonrecon.sh"):
        find_programs()
    for exe in ("PoissonReconServer", "PoissonReconClient"):
        (tmp_path / exe).write_text("#!/bin/sh\n")
        os.chmod(tmp_path / exe, 0o755)
    # an upstream build (no patch stamp beside it) is refused: it would take any connection
    with pytest.raises(ConfigError, match="not built with mpirecon's patches"):
        find_programs()
    (tmp_path / "MPIRECON_PATCH").write_text("0 an older patch\n")
    with pytest.raises(ConfigError, match="found 0"):
        find_programs()
    (tmp_path / "MPIRECON_PATCH").write_text(f"{PATCH_LEVEL} threads, files, handshake\n")
    assert find_programs() == (str(tmp_path / "PoissonReconServer"),
                               str(tmp_path / "PoissonReconClient"))


def test_the_patch_script_and_the_package_agree_on_the_patch_level():
    import runpy

    from conftest import REPO

    script = runpy.run_path(os.path.join(REPO, "scripts", "patch_poissonrecon.py"))
    assert script["PATCH_LEVEL"] == PATCH_LEVEL


def test_the_distributed_solver_is_for_poisson_only():
    with pytest.raises(ConfigError, match="Poisson solver"):
        ReconstructionConfig(method="bpa",
                             poisson=PoissonConfig(solver="distributed")).validate()
    with pytest.raises(ConfigError, match="poisson.solver must be one of"):
        PoissonConfig(solver="petsc").validate()


def test_server_and_client_command_lines():
    from mpirecon.poissonrecon.programs import client_command, server_command

    cmd = server_command("S", "p.ply", "tmp", "m.ply", 3, depth=10, partition_depth=7,
                         samples_per_node=1.5, point_weight=2.0, base_depth=5, linear_fit=True,
                         serial=True, address_prefix="10.1.")
    joined = " ".join(cmd)
    for part in ("--in p.ply", "--tempDir tmp", "--out m.ply", "--count 3", "--depth 10",
                 "--pDepth 7", "--scale 1.0", "--alignDir 0", "--density", "--keepSeparate",
                 "--verbose 2", "--linearFit", "--parallel 2", "--prefix 10.1.", "--port 0"):
        assert part in joined, part
    plain = server_command("S", "p", "t", "m", 1, depth=8, partition_depth=5,
                           samples_per_node=1.5, point_weight=2.0, base_depth=5,
                           linear_fit=False)
    assert "--prefix" not in plain and "--parallel" not in plain
    assert client_command("C", "h", 7) == ["C", "--address", "h", "--port", "7", "--multi", "1"]
    assert client_command("C", "h", 7, slabs=4, serial=True)[-4:] == ["--multi", "4",
                                                                       "--parallel", "2"]


def test_slab_layout_follows_the_problem_never_the_ranks():
    bbox = (0.0, 0.0, 0.0, 100.0, 100.0, 5.0)
    lattice = solver_lattice(bbox, 0.25, (0.0, 0.0, 0.0))   # depth 9: a cube 128 wide
    assert slab_layout(1, bbox, lattice) == (1, PARTITION_DEPTH) == (1, 6)
    # more slabs: a deeper partition, with PARTITIONS_PER_SLAB of them per slab at least
    assert slab_layout(12, bbox, lattice) == (12, 6)   # 50 of the 64 partitions: enough
    for wanted in (8, 40, 100):
        slabs, depth = slab_layout(wanted, bbox, lattice)
        assert slabs == wanted and depth > 5
        assert spanned_partitions(bbox, lattice, depth) >= PARTITIONS_PER_SLAB * wanted
        assert spanned_partitions(bbox, lattice, depth - 1) < PARTITIONS_PER_SLAB * wanted
    assert slab_layout(40, bbox, lattice)[0] > 32   # past the solver's default 32 partitions
    # the octree's depth and MAX_PARTITION_DEPTH bound the partitions: then a slab per
    # partition the data spans, at most
    slabs, depth = slab_layout(4096, bbox, lattice)
    assert depth == min(MAX_PARTITION_DEPTH, lattice.depth) == 9
    assert slabs == spanned_partitions(bbox, lattice, 9) < 4096
    # the solver refuses a base depth past the partition depth: the partitions follow it
    assert slab_layout(1, bbox, lattice, base_depth=7) == (1, 7)
    # a strip 5 wide and 100 long: its slabs follow its length (their cuts 5 long, not 100),
    # so 9 of them need no finer partitions than a square's (across it: 2^9, a slab of 1 m)
    strip = (0.0, 0.0, 0.0, 5.0, 100.0, 5.0)
    assert slab_axis(strip) == 1 and slab_axis(bbox) == 0
    assert slab_axis((0.0, 0.0, 0.0, 100.0, 5.0, 5.0)) == 0
    strip_lattice = solver_lattice(strip, 0.25, (0.0, 0.0, 0.0))
    assert slab_layout(9, strip, strip_lattice) == (9, 6)
    assert spanned_partitions(strip, strip_lattice, 6) == 51   # 2 m partitions, off the grid
    assert partition_files(9, 6) == 9 * 64
    with pytest.raises(ConfigError, match="poisson.slabs must be between"):
        PoissonConfig(slabs=MAX_SLABS + 1).validate()
    assert MAX_SLABS == 4096


def test_the_partition_files_bound_the_slabs_for_parallelism():
    bbox = (0.0, 0.0, 0.0, 4000.0, 4000.0, 50.0)                 # a city at 0.25 m: depth 14
    lattice = solver_lattice(bbox, 0.25, (0.0, 0.0, 0.0))
    most = most_slabs_for_files(bbox, lattice)
    assert 100 < most < MAX_SLABS
    assert partition_files(*slab_layout(most, bbox, lattice)) <= MAX_PARTITION_FILES
    assert partition_files(*slab_layout(most + 1, bbox, lattice)) > MAX_PARTITION_FILES
    assert most_slabs_for_files(bbox, lattice, limit=10_000) < most
    assert most_slabs_for_files(bbox, lattice, limit=1) == 1


def test_the_servers_memory_stops_the_partitions_deepening():
    """The server solves the shared coarse system down to the partition depth: its predicted
    peak grows about fourfold a level for the same slabs, and never with the slabs at the
    same depth; the layout deepens no further than the server may take (SERVER_MEMORY), with
    fewer partitions per slab there."""
    from mpirecon.planning.costmodel import (
        SERVER_BASE,
        SERVER_MEMORY,
        partition_cells,
        solve_server_peak,
    )

    bbox = (0.0, 0.0, 0.0, 4000.0, 4000.0, 50.0)                 # a city at 0.25 m: depth 14
    lattice = solver_lattice(bbox, 0.25, (0.0, 0.0, 0.0))
    surface = (4000 / 0.25) ** 2
    points = 16 * 4000.0 ** 2                                    # 16 points a square metre
    assert partition_cells(surface, 14, 14) == surface
    assert partition_cells(surface, 14, 10) == surface / 4 ** 4
    grows = [solve_server_peak(surface, lattice.depth, d, 64, points) - SERVER_BASE
             for d in (8, 9, 10)]
    assert grows[1] == pytest.approx(4 * grows[0]) and grows[2] == pytest.approx(4 * grows[1])
    # more slabs never cost the server more (its memory is free of them: patch level 3)
    assert solve_server_peak(surface, lattice.depth, 10, 512, points) <= \
        solve_server_peak(surface, lattice.depth, 10, 64, points)

    def fits(depth, slabs):
        return solve_server_peak(surface, lattice.depth, depth, slabs, points) <= SERVER_MEMORY

    free = slab_layout(1024, bbox, lattice)
    slabs, depth = slab_layout(1024, bbox, lattice, server_fits=fits)
    deeper = min(1024, spanned_partitions(bbox, lattice, depth + 1))
    assert depth < free[1] and fits(depth, slabs) and not fits(depth + 1, deeper)
    # as many slabs as the data spans at that depth: fewer partitions each than the balance's
    assert slabs == spanned_partitions(bbox, lattice, depth) < PARTITIONS_PER_SLAB * 1024
    # a small problem never meets the server's memory
    small = (0.0, 0.0, 0.0, 100.0, 100.0, 5.0)
    small_lattice = solver_lattice(small, 0.25, (0.0, 0.0, 0.0))

    def small_fits(depth, slabs):
        return solve_server_peak(400.0 ** 2, small_lattice.depth, depth, slabs,
                                 400.0 ** 2) <= SERVER_MEMORY

    assert slab_layout(40, small, small_lattice, server_fits=small_fits) == \
        slab_layout(40, small, small_lattice)
    most = most_slabs_for_files(bbox, lattice, server_fits=fits)
    assert partition_files(*slab_layout(most, bbox, lattice, server_fits=fits)) \
        <= MAX_PARTITION_FILES


def test_a_client_never_needs_more_files_than_its_partitions_and_threads_open():
    """A slab's padded partitions at once (at most all of them), two temporary files per
    thread, a socket per slab: the reference job's 2^11 partitions fit a hard limit of 4,096
    (upstream's client, 2 x 2^p + 3 while it partitioned, did not)."""
    assert open_files_needed(5, 1) == 32 + 2 + 1 + 32
    assert open_files_needed(5, 128, 3) == 32 + 256 + 3 + 32   # a big node's threads
    assert open_files_needed(12, 64) == 4096 + 128 + 1 + 32
    assert open_files_needed(11, 1, 3) < 4096


@pytest.mark.parametrize("size", [1, 2, 3, 5, 40])
@pytest.mark.parametrize("slabs", [1, 4, 9, 33])
def test_the_ranks_share_the_slabs_evenly(size, slabs):
    taken = [clients_of_rank(slabs, r, size) for r in range(size)]
    assert sum(taken) == slabs
    assert max(taken) - min(taken) <= 1
    assert taken == sorted(taken, reverse=True)    # the first ranks take the extra ones


def test_points_file_holds_the_chunks_in_id_order_whoever_holds_them():
    one_rank = point_offsets({0: 5, 1: 0, 2: 7, 3: 1})
    two_ranks = point_offsets({**{2: 7, 0: 5}, **{3: 1, 1: 0}})  # gathered in rank order
    assert one_rank == two_ranks == {0: 2, 1: 7, 2: 7, 3: 14}  # after the two anchors


def test_solver_auto_is_distributed_where_the_run_can_use_it(tmp_path, monkeypatch):
    from mpi4py import MPI

    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    monkeypatch.setenv("MPIRECON_POISSONRECON", str(tmp_path))
    auto = ReconstructionConfig()
    config, choice = choose_solver(MPI.COMM_SELF, auto, None)  # no programs
    assert config.poisson.solver == "open3d" and "not built" in choice["why"]
    assert choice["asked"] == "auto" and not choice["falls_back"]
    for exe in ("PoissonReconServer", "PoissonReconClient"):
        (tmp_path / exe).write_text("#!/bin/sh\n")
        os.chmod(tmp_path / exe, 0o755)
    config, choice = choose_solver(MPI.COMM_SELF, auto, None)  # an upstream build
    assert config.poisson.solver == "open3d" and "patches" in choice["why"]
    (tmp_path / "MPIRECON_PATCH").write_text(f"{PATCH_LEVEL}\n")
    config, choice = choose_solver(MPI.COMM_SELF, auto, None)
    assert config.poisson.solver == "distributed" and choice["falls_back"]
    config, choice = choose_solver(MPI.COMM_SELF, auto, "--workdir keeps chunks")
    assert config.poisson.solver == "open3d" and choice["why"] == "--workdir keeps chunks"
    asked = ReconstructionConfig(poisson=PoissonConfig(solver="distributed"))
    config, choice = choose_solver(MPI.COMM_SELF, asked, None)
    assert config.poisson.solver == "distributed" and not choice["falls_back"]
    bpa = ReconstructionConfig(method="bpa")
    assert choose_solver(MPI.COMM_SELF, bpa, None) == (bpa, None)


def test_without_open3d_auto_never_falls_back_and_what_needs_it_is_refused(tmp_path,
                                                                           monkeypatch):
    """Open3D is optional: a run that needs it (the chunk-by-chunk solver, asked for or
    chosen by auto, ball pivoting, alpha shapes) is refused before any work, naming the flag
    and the extra; the distributed default runs, with no fallback to fall back to."""
    from mpi4py import MPI

    from mpirecon.poissonrecon import solve

    monkeypatch.setattr(solve, "open3d_installed", lambda poisson=False: False)
    monkeypatch.setattr(solve, "open3d_problem", lambda poisson=False: (
        "needs Open3D, which does not import here (No module named 'open3d')"))
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    monkeypatch.setenv("MPIRECON_POISSONRECON", str(tmp_path))
    auto = ReconstructionConfig()
    _refused(lambda: choose_solver(MPI.COMM_SELF, auto, None),
             r"^--solver auto \(PoissonRecon's programs are not built.*\) needs Open3D, which "
             r"does not import here \(No module named 'open3d'\): pip install "
             r"'mpirecon\[open3d\]' installs it")
    for exe in ("PoissonReconServer", "PoissonReconClient"):
        (tmp_path / exe).write_text("#!/bin/sh\n")
        os.chmod(tmp_path / exe, 0o755)
    (tmp_path / "MPIRECON_PATCH").write_text(f"{PATCH_LEVEL}\n")
    config, choice = choose_solver(MPI.COMM_SELF, auto, None)
    assert config.poisson.solver == "distributed" and not choice["falls_back"]
    _refused(lambda: choose_solver(MPI.COMM_SELF, auto, "--workdir keeps chunks"),
             r"^--solver auto \(--workdir keeps chunks\) needs Open3D")
    asked = ReconstructionConfig(poisson=PoissonConfig(solver="open3d"))
    _refused(lambda: choose_solver(MPI.COMM_SELF, asked, None), r"^--solver open3d needs")
    for method in ("bpa", "alpha"):
        _refused(lambda m=method: choose_solver(MPI.COMM_SELF, ReconstructionConfig(method=m),
                                                None), rf"^--method {method} needs")


def test_an_open3d_too_old_for_poisson_runs_ball_pivoting_and_alpha_only(tmp_path, monkeypatch):
    """Open3D 0.18 (the newest for glibc 2.27: RHEL 8 and 9) has ball pivoting and alpha
    shapes but a Poisson without the parameters mpirecon passes: the methods run, the
    chunk-by-chunk solver is refused naming the release it needs, auto does not fall back."""
    import importlib.machinery
    import sys
    import types

    from mpi4py import MPI

    from mpirecon.surface import engine

    fake = types.ModuleType("open3d")
    fake.__version__ = "0.18.0"
    fake.__spec__ = importlib.machinery.ModuleSpec("open3d", None)
    monkeypatch.setitem(sys.modules, "open3d", fake)
    monkeypatch.setattr(engine, "_installed_version", lambda: "0.18.0")
    assert engine.open3d_problem() is None and engine.open3d_installed()
    assert not engine.open3d_installed(poisson=True)
    assert "0.20 or newer" in engine.open3d_problem(poisson=True)
    for method in ("bpa", "alpha"):
        config = ReconstructionConfig(method=method)
        assert choose_solver(MPI.COMM_SELF, config, None) == (config, None)
    asked = ReconstructionConfig(poisson=PoissonConfig(solver="open3d"))
    _refused(lambda: choose_solver(MPI.COMM_SELF, asked, None),
             r"^--solver open3d needs Open3D 0\.20 or newer, whose Poisson takes .*; this is "
             r"0\.18\.0: pip install 'mpirecon\[open3d\]'")
    monkeypatch.setenv("MPIRECON_POISSONRECON", str(tmp_path))
    for exe in ("PoissonReconServer", "PoissonReconClient"):
        (tmp_path / exe).write_text("#!/bin/sh\n")
        os.chmod(tmp_path / exe, 0o755)
    (tmp_path / "MPIRECON_PATCH").write_text(f"{PATCH_LEVEL}\n")
    config, choice = choose_solver(MPI.COMM_SELF, ReconstructionConfig(), None)
    assert config.poisson.solver == "distributed" and not choice["falls_back"]


def _refused(call, pattern: str) -> None:
    """``call`` raises the ConfigError whose command-line wording matches ``pattern``."""
    import re

    with pytest.raises(ConfigError) as caught:
        call()
    assert re.search(pattern, caught.value.flag_message), caught.value.flag_message


def test_seam_rows_name_each_pair_of_chunks_and_its_welds(tmp_path):
    from mpirecon.merge.weld import shared_seam_rows

    plane = grid_mesh(n=24, size=12.0)
    chunks = make_grid((0.0, 0.0, 12.0, 12.0), 2, 2, 0.1)
    results = [finish_shared(s, None, 0.5)
               for s in chunk_surfaces(plane, np.ones(plane.n_vertices), chunks,
                                       tmp_path)]
    reps = shared_vertex_reps({r.chunk.id: r.shared for r in results})
    rows = shared_seam_rows(reps, 2, (np.array([0.0, 6.0, 12.0]), np.array([0.0, 6.0, 12.0])))
    sides = {tuple(r["chunks"]): (r["axis"], r["at"]) for r in rows}
    assert sides[(0, 1)] == sides[(2, 3)] == ("x", 6.0)
    assert sides[(0, 2)] == sides[(1, 3)] == ("y", 6.0)
    assert set(sides) <= {(0, 1), (2, 3), (0, 2), (1, 3), (0, 3), (1, 2)}
    assert all(sides[p][0] == "corner" for p in sides if p in ((0, 3), (1, 2)))
    assert sum(r["welded_vertices"] for r in rows) == len(reps)
    assert all(r["largest_gap"] == 0.0 and r["welded_vertices"] > 0 for r in rows)


def test_nothing_reaches_past_the_runs_outer_sides(tmp_path):
    plane = grid_mesh(n=24, size=12.0)
    chunks = make_grid((1.0, 1.0, 11.0, 11.0), 2, 1, 0.1)  # a --bbox inside the mesh
    surfaces = chunk_surfaces(plane, np.ones(plane.n_vertices), chunks, tmp_path)
    for s in surfaces:
        s.details["extent_xy"] = (1.0, 1.0, 11.0, 11.0)
    results = [finish_shared(s, None, 0.5) for s in surfaces]
    out, welded = merged(results)
    assert welded > 0 and out.n_triangles > 0.5 * plane.n_triangles
    assert out.vertices[:, :2].min() >= 1.0 and out.vertices[:, :2].max() <= 11.0
    assert open_edges(out) == open_edges(grid_mesh(n=20, size=10.0))  # no crack at x = 6
