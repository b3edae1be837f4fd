"""The distributed solver's own programs (scripts/build_poissonrecon.sh builds them, patched by
scripts/patch_poissonrecon.py) on a small synthetic survey, outside a run: the slab files make
the one merged mesh, to the bit; a box is cut from the slab files that reach it alone; a
stranger on the server's port is refused, never waited for, and changes nothing; many threads
under the open-file limit the client used to set itself; the threads a client is given; the
server's memory free of the slabs and its coarse maps one at a time; its load balance the same
as upstream's; a build trained on its profile, and the points it trained on; a slab without
padding spared the padded passes, and 32-bit node indices, both to the same bytes; a rank's nap
between its polls ends when its solver processes do."""

import builtins
import hashlib
import os
import re
import resource
import socket
import subprocess
import threading
import time
from typing import NamedTuple

import numpy as np
import pytest
from mpi4py import MPI
from synthetic import survey

from mpirecon.config import ReconstructionConfig
from mpirecon.errors import SolveFailed
from mpirecon.geometry.grid import Box
from mpirecon.poissonrecon import processes
from mpirecon.poissonrecon.cut import cut_boxes
from mpirecon.poissonrecon.balance import SEARCH_ENV
from mpirecon.poissonrecon.programs import (
    FILES_ENV,
    GATHER_ENV,
    PADDED_PASSES_ENV,
    SLAB_FILES_ENV,
)
from mpirecon.poissonrecon.processes import solve
from mpirecon.poissonrecon.programs import (
    POINT_DTYPE,
    TOKEN_ENV,
    client_command,
    find_programs,
    load_balance_said,
    point_records,
    points_header,
    server_address,
    server_command,
    write_points_ply,
)
from mpirecon.poissonrecon.slabmesh import cut_slabs, read_slab_header, slab_path
from mpirecon.poissonrecon.slabs import anchor_records, slab_layout, slab_extents, solver_lattice
from mpirecon.poissonrecon.weights import write_weights

SLABS = 4
CELL = 0.25


def points_file(folder, cell: float):
    """The small synthetic survey's points file as the pipeline writes it (anchors, then
    points relative to the cube's corner), its cube of ``cell`` cells and its extent."""
    xyz = survey(size=(60.0, 40.0), density=4.0)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    bbox = (*lo, *hi)
    lattice = solver_lattice(bbox, cell, tuple(lo))
    records = np.concatenate([anchor_records(lattice),
                              point_records(xyz - np.asarray(lattice.corner),
                                            np.tile([0.0, 0.0, 1.0], (len(xyz), 1)))])
    points = str(folder / "points.ply")
    with open(points, "wb") as fh:
        fh.write(points_header(len(records)))
        fh.write(records.tobytes())
    return points, lattice, bbox


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    """A points file, its cube and partition depth."""
    points, lattice, bbox = points_file(tmp_path_factory.mktemp("solver"), CELL)
    slabs, depth = slab_layout(SLABS, bbox, lattice)
    assert slabs == SLABS
    return points, lattice, depth, bbox


def run_solve(problem, work, threads=1, weights=None, slabs=SLABS):
    """processes.solve on one rank, as the pipeline runs it: the slab files' prefix and
    what the processes did (``weights``: the load balance's weights file, if any)."""
    points, lattice, depth, _ = problem
    os.makedirs(work, exist_ok=True)
    out = os.path.join(work, "mesh.ply")
    run = solve(MPI.COMM_SELF, find_programs(), points, out, str(work), lattice,
                ReconstructionConfig(), threads, slabs, depth, weights=weights)
    return out, run


@pytest.fixture(scope="module")
def clean(problem, tmp_path_factory):
    out, run = run_solve(problem, tmp_path_factory.mktemp("clean"))
    return out, run, [open(slab_path(out, i), "rb").read() for i in range(SLABS)]


def start_server(problem, work, token, keep_separate=True, slabs=SLABS):
    """The server alone (the caller connects what it likes): the process, its log, the mesh's
    path and the address it listens on."""
    points, lattice, depth, _ = problem
    os.makedirs(work, exist_ok=True)
    out, log_path = os.path.join(work, "mesh.ply"), os.path.join(work, "server.log")
    cmd = server_command(find_programs()[0], points, str(work), out, slabs, depth=lattice.depth,
                         partition_depth=depth, samples_per_node=1.5, point_weight=2.0,
                         base_depth=5, linear_fit=False, serial=True,
                         keep_separate=keep_separate)
    log = open(log_path, "wb")
    server = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                              env={**os.environ, TOKEN_ENV: token, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        address = server_address(open(log_path).read())
        if address:
            return server, log_path, out, address
        time.sleep(0.05)
    server.kill()
    raise AssertionError(open(log_path).read())


def start_client(address, token, slabs=SLABS, threads=1, preexec=None, log_path=None):
    log = open(log_path, "wb") if log_path else subprocess.DEVNULL
    return subprocess.Popen(client_command(find_programs()[1], *address, slabs=slabs,
                                           serial=threads == 1),
                            stdout=log, stderr=subprocess.STDOUT, preexec_fn=preexec,
                            env={**os.environ, TOKEN_ENV: token,
                                 "OMP_NUM_THREADS": str(threads)})


def finish(*procs, timeout=120):
    codes = [p.wait(timeout=timeout) for p in procs]
    return codes


def test_the_slab_files_make_the_one_merged_mesh(problem, clean, tmp_path):
    _, lattice, depth, bbox = problem
    out, run, _ = clean
    ranges = slab_extents(run.slab_ranges, lattice, depth)
    files = [read_slab_header(slab_path(out, i)) for i in range(SLABS)]
    # the same solve, merged by the server into one mesh
    server, _, merged_path, address = start_server(problem, tmp_path, "t" * 32,
                                                   keep_separate=False)
    client = start_client(address, "t" * 32)
    assert finish(server, client) == [0, 0]
    merged = [read_slab_header(merged_path)]
    assert sum(f.vertices - f.shared_after for f in files) == merged[0].vertices
    corner = np.asarray(lattice.corner)
    x0, y0, x1, y1 = bbox[0], bbox[1], bbox[3], bbox[4]
    boxes = [Box(x0, y0, x1, y1, closed_x=True, closed_y=True),       # everything
             Box(x0 + 5, y0 + 5, ranges[1][1] + 3.0, y1 - 5),          # across a boundary
             Box(ranges[2][0] + 0.5, y0, ranges[2][1] - 0.5, y1)]      # inside one slab
    from_slabs, read = cut_boxes(files, ranges, boxes, corner, CELL)
    from_merged = cut_slabs(merged, [0], boxes, corner)
    assert read == list(range(SLABS))
    for a, b in zip(from_slabs, from_merged):
        assert len(a.triangles) > 100
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.densities, b.densities)
        np.testing.assert_array_equal(a.triangles, b.triangles)
    # every slab's vertices lie in its x-range (the cut relies on it)
    for f, (a, b) in zip(files, ranges):
        (cut,) = cut_slabs([f], [0], [Box(-1e12, -1e12, 1e12, 1e12)], corner)
        x = cut.vertices[:, 0].astype(float) + corner[0]
        assert len(x) == f.vertices and x.min() >= a - 1e-3 and x.max() <= b + 1e-3


def test_the_server_holds_one_slabs_coarse_map_at_a_time(clean):
    """Upstream's server keeps every slab's coarse map (the client's node to its own) until
    its coarse solve ends, which grew it with the slabs (docs/performance.md, "The server").
    The patched one writes each map to a file in the temporary directory, unlinked at once,
    as it is made, and reads it back for that slab alone: it says so when the last is done,
    with the bytes that waited on disk, and leaves no file behind."""
    out, _, _ = clean
    work = os.path.dirname(out)
    with open(os.path.join(work, "server.log")) as fh:
        said = re.search(r"mpirecon: (\d+) coarse maps held one at a time \((\d+) B on disk\)",
                         fh.read())
    assert said, "the server did not hold its coarse maps one at a time"
    assert int(said[1]) == SLABS and int(said[2]) > 0
    assert not [n for n in os.listdir(work) if n.startswith("mpirecon_coarse_maps")]


def test_the_servers_load_balance_cuts_as_upstreams_does(problem, clean, tmp_path, monkeypatch):
    """The patched server cuts the partitions into slabs by mpirecon's exact search (patch
    level 4) and says so in its log; with upstream's search (MPIRECON_LOAD_BALANCE=upstream)
    it cuts the same slabs, and they are the same meshes, byte for byte."""
    out, run, meshes = clean
    with open(os.path.join(os.path.dirname(out), "server.log")) as fh:
        said = load_balance_said(fh.read())
    assert said and said["slabs"] == SLABS and said["partitions"] == 2 ** problem[2]
    monkeypatch.setenv(SEARCH_ENV, "upstream")
    upstream, upstream_run = run_solve(problem, tmp_path / "upstream")
    with open(tmp_path / "upstream" / "server.log") as fh:
        log = fh.read()
    assert "load balance (upstream's search)" in log and load_balance_said(log) is None
    assert upstream_run.slab_ranges == run.slab_ranges
    assert [open(slab_path(upstream, i), "rb").read() for i in range(SLABS)] == meshes


def test_the_servers_load_balance_takes_mpirecons_weights(problem, clean, tmp_path):
    """With a weights file (patch level 7) the server balances each partition's points plus
    its weight, and says so: weights of zero cut as points alone do, to the same bytes; heavy
    weights on the first slab's partitions move its cut towards them; a file that does not
    hold one weight per partition fails the server, saying why."""
    out, run, meshes = clean
    _, _, depth, _ = problem
    partitions = 2 ** depth
    zero = str(tmp_path / "zero.txt")
    write_weights(zero, np.zeros(partitions, dtype=np.int64))
    zero_out, zero_run = run_solve(problem, tmp_path / "zero", weights=zero)
    log = open(tmp_path / "zero" / "server.log").read()
    assert f"mpirecon: load balance weighted: 0 added over {partitions} partitions" in log
    assert zero_run.slab_ranges == run.slab_ranges
    assert [open(slab_path(zero_out, i), "rb").read() for i in range(SLABS)] == meshes
    first, end = run.slab_ranges[0]
    heavy = np.zeros(partitions, dtype=np.int64)
    heavy[first:end] = 10 ** 6  # far more than the points: the first slab must narrow
    path = str(tmp_path / "heavy.txt")
    write_weights(path, heavy)
    _, heavy_run = run_solve(problem, tmp_path / "heavy", weights=path)
    said = load_balance_said(open(tmp_path / "heavy" / "server.log").read())
    assert said["weights_added"] == heavy.sum()
    assert heavy_run.slab_ranges[0][1] < end
    assert said["largest_slab_points"] >= 10 ** 6
    short = str(tmp_path / "short.txt")
    write_weights(short, np.zeros(partitions - 1, dtype=np.int64))
    with pytest.raises(SolveFailed, match="load balance weights for"):
        run_solve(problem, tmp_path / "short", weights=short)


PARTITIONED = re.compile(r"mpirecon: partitioned (\d+) points of connection (\d+) into (\d+) "
                         r"files of (\d+) partitions")
MERGED = re.compile(r"mpirecon: merged partitions \[ (\d+) , (\d+) \) from (\d+) files")


def test_partition_files_are_made_only_where_there_are_points(problem, clean, tmp_path,
                                                             monkeypatch):
    """Upstream's client makes a file for every partition of every slab's connection
    (SLABS x 2^p) and its merges open them all. Patched (level 5), a connection's file of a
    partition is made with its first points, every file made is read once, by the merge of
    the slab it falls in, and nothing else is opened; with buffers so small that every file is
    appended to many times, and with upstream's files (MPIRECON_PARTITION_FILES=upstream), the
    same slab meshes, byte for byte."""
    out, run, meshes = clean
    points, _, depth, _ = problem
    with open(os.path.join(os.path.dirname(out), "client-0.log")) as fh:
        log = fh.read()
    parts, merges = PARTITIONED.findall(log), MERGED.findall(log)
    assert sorted(int(p[1]) for p in parts) == list(range(SLABS))
    assert all(int(p[3]) == 2 ** depth for p in parts)
    with open(points, "rb") as fh:  # every record of the points file, the anchors too
        records = int(re.search(rb"element vertex (\d+)", fh.read(4096))[1])
    # (upstream's partition leaves out a point on the cube's far face, and says so)
    outside = sum(int(n) for n in re.findall(r"Out of range count: (\d+)", log))
    assert sum(int(p[0]) for p in parts) + outside == records and outside <= 2
    made = sum(int(p[2]) for p in parts)
    assert SLABS <= made <= SLABS * 2 ** depth // 3  # 65 of 256 when measured
    assert [(int(a), int(b)) for a, b, _ in merges] == run.slab_ranges
    assert sum(int(m[2]) for m in merges) == made
    # buffers of 2 kB in all: each file written many times over, appended to
    monkeypatch.setenv("MPIRECON_PARTITION_BUFFER_BYTES", "2048")
    appended, _ = run_solve(problem, tmp_path / "appended")
    with open(tmp_path / "appended" / "client-0.log") as fh:
        writes = [int(n) for n in re.findall(r"files of \d+ partitions \((\d+) writes", fh.read())]
    assert sum(writes) > 10 * made
    assert [open(slab_path(appended, i), "rb").read() for i in range(SLABS)] == meshes
    monkeypatch.delenv("MPIRECON_PARTITION_BUFFER_BYTES")
    monkeypatch.setenv(FILES_ENV, "upstream")
    upstream, _ = run_solve(problem, tmp_path / "upstream")
    with open(tmp_path / "upstream" / "client-0.log") as fh:
        assert not PARTITIONED.search(fh.read())
    assert [open(slab_path(upstream, i), "rb").read() for i in range(SLABS)] == meshes


def test_the_servers_phases_are_read_from_its_log(clean):
    """The server logs each stage (partition, reconstruction, merge) with its wall time and
    the peaks so far, and each step of the reconstruction (its wait for the clients, its own
    work, its send): the run keeps them in order, a stage no shorter than its steps, the
    server's peak never falling."""
    _, run, _ = clean
    names = [p["name"] for p in run.server_phases]
    assert names[0] == "partition" and names[-1] == "merge" and "reconstruction" in names
    for step in ("coarse solve: wait for the clients", "coarse solve", "coarse solve: send",
                 "boundary trees: wait for the clients", "point weights"):
        assert step in names
    stages = {p["name"]: p for p in run.server_phases if "client_peak_bytes" in p}
    steps = run.server_phases[1:names.index("reconstruction")]
    assert stages["reconstruction"]["seconds"] >= sum(p["seconds"] for p in steps) - 0.5
    peaks = [p["server_peak_bytes"] for p in run.server_phases if "server_peak_bytes" in p]
    # (the stages give whole MB, the steps tenths)
    assert peaks[0] > 0 and all(b >= a - (1 << 20) for a, b in zip(peaks, peaks[1:]))
    # its resident set in a step, sampled by the server, within the peak its rank sampled
    sampled = [p["server_rss_bytes"] for p in run.server_phases if "server_rss_bytes" in p]
    assert 0 < max(sampled) <= run.server_peak * 1.05 + (2 << 20)
    assert all(p["seconds"] >= 0 for p in run.server_phases)
    assert stages["partition"]["client_peak_bytes"] > 0
    assert any(p.get("bytes", 0) > 1 << 20 for p in run.server_phases)  # the coarse system
    assert run.slab_files == {"written_by": "their clients", "slabs": SLABS,
                              "vertices": run.slab_files["vertices"],
                              "faces": run.slab_files["faces"]}


class Solved(NamedTuple):
    files: list[bytes]  # each slab file's bytes
    server: str         # the server's log
    client: str         # the client's log (one client, on this rank, solves every slab)
    work: object        # the folder it ran in


def solved_with(problem, tmp_path, monkeypatch, env: str, how: str, slabs: int) -> Solved:
    """The problem solved on ``slabs`` slabs with the solver's variable ``env`` set to
    ``how``, as the pipeline runs it (one rank, one thread), in a folder of its own."""
    work = tmp_path / f"{how}-{slabs}"
    os.makedirs(work)
    monkeypatch.setenv(env, how)
    out, _ = run_solve(problem, work, slabs=slabs)
    logs = [open(work / name).read() for name in ("server.log", "client-0.log")]
    return Solved([open(slab_path(out, i), "rb").read() for i in range(slabs)], *logs, work)


SLAB_FILES = re.compile(r"mpirecon: slab files written by (their clients|the server): (\d+) "
                        r"slabs, (\d+) vertices, (\d+) faces")


@pytest.mark.parametrize("slabs", [SLABS, 1])
def test_each_client_writes_its_own_slabs_file(problem, clean, tmp_path, monkeypatch, slabs):
    """Upstream's merge passes every slab's mesh through the server, which writes the slab
    files. Patched (level 6), the server reads only the slabs' headers and each client writes
    its own slab's file, the vertices it shares with its neighbours averaged as the server
    averages them: the same files, byte for byte, as upstream's merge
    (MPIRECON_SLAB_FILES=upstream) writes, with shared vertices between slabs and with one
    slab alone; and no temporary polygon files."""
    ours = solved_with(problem, tmp_path, monkeypatch, SLAB_FILES_ENV, "clients", slabs)
    upstream = solved_with(problem, tmp_path, monkeypatch, SLAB_FILES_ENV, "upstream", slabs)
    said, upstream_said = SLAB_FILES.search(ours.server), SLAB_FILES.search(upstream.server)
    assert said[1] == "their clients" and upstream_said[1] == "the server"
    assert said.groups()[1:] == upstream_said.groups()[1:] and int(said[2]) == slabs
    mine, work = ours.files, ours.work
    assert mine == upstream.files
    headers = [read_slab_header(slab_path(str(work / "mesh.ply"), i)) for i in range(slabs)]
    assert sum(h.vertices for h in headers) == int(said[3])
    assert sum(h.faces for h in headers) == int(said[4]) > 1000
    if slabs > 1:
        assert all(h.shared_after > 0 for h in headers[:-1])
        assert mine == clean[2]
    assert not [n for n in os.listdir(work) if "polygons" in n]


PADDED_PASS = "Set padded FEM constraints"
_PADDED = re.compile(r"^Input Points / Padded Input Points / Samples / Padded Samples: "
                     r"\d+ / (\d+) / \d+ / \d+", re.M)


@pytest.mark.parametrize("slabs", [1, SLABS])
def test_a_slab_without_padding_skips_the_padded_passes_to_the_same_bytes(
        problem, tmp_path, monkeypatch, slabs):
    """Upstream's client makes a second pass over its whole tree for its padding's points,
    also for a slab that has none (one slab alone), where it adds nothing. Patched (level 8)
    the client skips it there: the same slab files, byte for byte, as with the passes run
    anyway (MPIRECON_PADDED_PASSES=always); slabs that have padding still make it, one pass
    each."""
    skipped = solved_with(problem, tmp_path, monkeypatch, PADDED_PASSES_ENV, "when-padded",
                          slabs)
    always = solved_with(problem, tmp_path, monkeypatch, PADDED_PASSES_ENV, "always", slabs)
    log, always_log = skipped.client, always.client
    assert skipped.files == always.files
    padded = [int(n) for n in _PADDED.findall(log)]
    assert len(padded) == slabs and always_log.count(PADDED_PASS) == slabs
    assert log.count(PADDED_PASS) == sum(n > 0 for n in padded)
    if slabs == 1:
        assert padded == [0] and PADDED_PASS not in log
    else:  # every slab beside another reads its neighbours' points
        assert all(n > 0 for n in padded)


_GATHERED = re.compile(r"^mpirecon: FEM constraints gathered at (\d+) of (\d+) nodes", re.M)


@pytest.mark.parametrize("slabs", [2, SLABS])
def test_constraints_gathered_where_coefficients_reach_are_the_bytes_of_every_node(
        problem, tmp_path, monkeypatch, slabs):
    """Upstream's FEM constraint pass gathers at every node of the tree; a padded slab's
    second pass has coefficients on its padding's few nodes only. Patched (level 9) a pass
    where under one node in eight carries one gathers only at the nodes they reach: the
    same slab files, byte for byte, as gathering everywhere (MPIRECON_CONSTRAINT_GATHER=
    everywhere), each padded slab's pass at a small share of its nodes, the interior's as
    upstream."""
    reached = solved_with(problem, tmp_path, monkeypatch, GATHER_ENV, "where-reached", slabs)
    everywhere = solved_with(problem, tmp_path, monkeypatch, GATHER_ENV, "everywhere", slabs)
    assert reached.files == everywhere.files
    gathered = [(int(a), int(b)) for a, b in _GATHERED.findall(reached.client)]
    padded = [int(n) for n in _PADDED.findall(reached.client)]
    assert len(padded) == slabs and all(n > 0 for n in padded)
    assert len(gathered) == slabs  # one sparse pass a slab: its padding's
    assert all(0 < at < nodes / 4 for at, nodes in gathered), gathered
    assert not _GATHERED.search(everywhere.client) and not _GATHERED.search(everywhere.server)


# the synthetic survey's four slab files as solver patch level 7 wrote them (64-bit node
# indices; benchmarks/engine_benchmark.py compares the levels on the example block too)
LEVEL_7_SLAB_FILES = "150088c8a4e59c8120e752da795b6134be4a4f1ea297d726f59bf6aea956652d"


def test_32_bit_node_indices_solve_to_the_bytes_of_64_bit_ones(clean):
    """Since patch level 8 the client and server index the octree's nodes with 32-bit
    integers, where upstream's BIG_DATA made them 64-bit: no arithmetic changes, so the slab
    files are those level 7 wrote, to the byte (and so are level 9's, which gathers the
    padded slabs' constraints only where their coefficients reach)."""
    digest = hashlib.sha256()
    for data in clean[2]:
        digest.update(data)
    assert digest.hexdigest() == LEVEL_7_SLAB_FILES


@pytest.mark.parametrize("files", ["bounded", "upstream"])
def test_a_client_partitions_under_an_open_file_limit_below_the_partitions(problem, tmp_path,
                                                                          monkeypatch, files):
    """2^6 partitions under a hard limit of 60 open files: upstream's client opens a file for
    every partition at once (64, beside its sockets) and fails; the patched one, one at a
    time, solves (its solve still opens its largest slab's padded partitions together: 42
    here, the last slab's 38 mostly empty partitions and 4 of padding)."""
    token = "f" * 32
    monkeypatch.setenv(FILES_ENV, files)
    server, _, _, address = start_server(problem, tmp_path / files, token)
    client = start_client(address, token, preexec=lower_soft_limit(60, hard=True),
                          log_path=str(tmp_path / f"{files}.log"))
    client_code = client.wait(timeout=120)
    if client_code != 0:
        server.kill()
    server_code = server.wait(timeout=60)
    said = open(tmp_path / f"{files}.log").read()
    if files == "upstream":
        assert client_code != 0 and "Could not open file for writing" in said
    else:
        assert client_code == 0 and server_code == 0, said[-2000:]


def test_the_servers_memory_does_not_grow_with_the_slabs(tmp_path):
    """Upstream's server grew as slabs x 4^pDepth (its load balance's table of every range of
    partitions, and every slab's coarse map): on this survey over 2^9 partitions it took 129
    MB with 2 slabs and 181 MB with 32. Patched, 32 slabs cost it no more than 2 (134 and
    133 MB when measured)."""
    points, lattice, _ = points_file(tmp_path, 0.05)   # an octree of depth 12
    peaks = {}
    for slabs in (2, 32):
        work = tmp_path / f"slabs-{slabs}"
        work.mkdir()
        run = solve(MPI.COMM_SELF, find_programs(), points, str(work / "mesh.ply"), str(work),
                    lattice, ReconstructionConfig(), 1, slabs, 9)
        peaks[slabs] = run.server_peak
    assert 0 < peaks[32] < 1.1 * peaks[2], peaks


def test_a_box_is_cut_without_the_other_slabs_files(problem, clean, tmp_path, monkeypatch):
    _, lattice, depth, bbox = problem
    out, run, data = clean
    ranges = slab_extents(run.slab_ranges, lattice, depth)
    copies = str(tmp_path / "mesh.ply")
    for i, raw in enumerate(data):
        with open(slab_path(copies, i), "wb") as fh:
            fh.write(raw)
    files = [read_slab_header(slab_path(copies, i)) for i in range(SLABS)]
    box = Box(ranges[0][0], bbox[1], ranges[0][1] - 1.0, bbox[4])
    expect, read = cut_boxes(files, ranges, [box], np.asarray(lattice.corner), CELL)
    assert read == [0]
    for i in range(1, SLABS):  # the others gone; and every open recorded
        os.remove(slab_path(copies, i))
    opened, real_open = [], builtins.open

    def spying_open(path, *args, **kwargs):
        opened.append(os.fspath(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", spying_open)
    (again,), _ = cut_boxes(files, ranges, [box], np.asarray(lattice.corner), CELL)
    monkeypatch.undo()
    assert set(opened) == {slab_path(copies, 0)}
    np.testing.assert_array_equal(again.triangles, expect[0].triangles)
    assert len(again.triangles) > 100


def test_strangers_on_the_port_are_refused_before_the_clients(problem, clean, tmp_path):
    """First on the port: a stranger sending the wrong bytes and staying, one that connects and
    leaves, one that says nothing (dropped after 10 s), a client of another run (another
    token); then the run's client: the solve ends, with the clean solve's mesh."""
    token = "a" * 32
    server, log_path, out, address = start_server(problem, tmp_path, token)
    host, port = address
    wrong = socket.create_connection((host, port))
    wrong.sendall(b"GET / HTTP/1.0\r\n\r\n" + b"x" * 20)
    socket.create_connection((host, port)).close()
    silent = socket.create_connection((host, port))
    other_run = start_client(address, "b" * 32, slabs=1)
    time.sleep(0.5)
    began = time.monotonic()
    client = start_client(address, token)
    assert finish(server, client) == [0, 0], open(log_path).read()[-2000:]
    assert time.monotonic() - began < 90
    other_run.kill()
    wrong.close()
    silent.close()
    assert open(log_path).read().count("refused a connection") == 4
    assert [open(slab_path(out, i), "rb").read() for i in range(SLABS)] == clean[2]


def test_strangers_during_a_run_change_nothing(problem, clean, tmp_path):
    """A run with someone connecting to every port the server might use, over and over while
    it solves: it ends as the clean one, to the byte."""
    stop = threading.Event()
    work = tmp_path / "run"

    def knock():
        while not stop.is_set():
            address = server_address(open(work / "server.log").read()) \
                if os.path.exists(work / "server.log") else None
            if address:
                try:
                    with socket.create_connection(address, timeout=1) as s:
                        s.sendall(os.urandom(32))
                except OSError:
                    pass
            time.sleep(0.02)

    thread = threading.Thread(target=knock, daemon=True)
    thread.start()
    try:
        out, run = run_solve(problem, work)
    finally:
        stop.set()
        thread.join()
    assert run.refused > 0
    assert [open(slab_path(out, i), "rb").read() for i in range(SLABS)] == clean[2]


def lower_soft_limit(files, hard=False):
    """A preexec_fn: the soft open-file limit (and the hard one too, with ``hard``) set to
    ``files``."""
    def limit():
        top = files if hard else resource.getrlimit(resource.RLIMIT_NOFILE)[1]
        resource.setrlimit(resource.RLIMIT_NOFILE, (files, top))
    return limit


def test_many_threads_under_the_limit_the_client_used_to_set(problem, tmp_path):
    """Upstream's client lowers its soft open-file limit to 2 x 2^pDepth + 3 (67 at the
    default depth) and then opens temporary files per thread: with 64 threads it fails, as on
    a 64-thread node (reproduced here by running it under that limit). mpirecon's processes
    raise the soft limit to the hard one and the patched client never lowers it: the same 64
    threads under the same inherited limit solve."""
    token = "c" * 32
    server, _, _, address = start_server(problem, tmp_path / "capped", token, slabs=1)
    client = start_client(address, token, slabs=1, threads=64, preexec=lower_soft_limit(67),
                          log_path=str(tmp_path / "capped.log"))
    client_code = client.wait(timeout=120)
    server.kill()
    server.wait()
    assert client_code != 0
    assert "Failed to open temporary file" in open(tmp_path / "capped.log").read()

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (67, hard))  # what the rank itself has
    try:
        _, run = run_solve(problem, tmp_path / "run", threads=64)
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    assert run.client_peaks[0] > 0


def test_a_node_whose_hard_limit_is_too_low_is_refused_before_anything_starts(monkeypatch):
    monkeypatch.setattr(processes.resource, "getrlimit", lambda _: (64, 64))
    refusal = processes._files_refusal(12, 1, 1)
    assert refusal is not None and "ulimit -Hn" in str(refusal) and "4131" in str(refusal)
    monkeypatch.setattr(processes.resource, "getrlimit", lambda _: (64, 1 << 20))
    assert processes._files_refusal(12, 128, 4) is None


@pytest.mark.parametrize("threads", [1, 2])
def test_a_client_computes_with_the_threads_it_is_given(problem, tmp_path, threads):
    _, run = run_solve(problem, tmp_path, threads=threads)
    assert run.client_threads == [threads]
    assert run.slabs_per_rank == [SLABS] and run.server_peak > 0


def test_the_solver_is_built_with_its_profile():
    """scripts/build_poissonrecon.sh trains the compiler on one solve and records it; a build
    that fell back to no profile (the training solve failed) is a slower solver, not a pass."""
    with open(os.path.join(os.path.dirname(find_programs()[0]), "MPIRECON_BUILD")) as fh:
        how = fh.read()
    assert "profile-guided" in how, how


def _training_script() -> dict:
    import runpy

    return runpy.run_path(os.path.join(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))), "scripts", "solver_training.py"))


def test_the_training_points_are_a_surface_in_the_unit_cube(tmp_path):
    """What the profile-guided build solves (scripts/solver_training.py): the points file
    the server reads, inside the unit cube, with unit normals."""
    out = tmp_path / "training.ply"
    write_points_ply(str(out), *_training_script()["block"](5000, 1))
    data = out.read_bytes()
    header = points_header(5000)
    assert data.startswith(header)
    rows = np.frombuffer(data[len(header):], dtype=POINT_DTYPE)
    assert len(rows) == 5000
    xyz = np.column_stack([rows["x"], rows["y"], rows["z"]])
    normals = np.column_stack([rows["nx"], rows["ny"], rows["nz"]])
    assert ((xyz > 0) & (xyz < 1)).all()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)


@pytest.mark.slow
def test_the_training_solves_run_as_mpirecon_runs_the_solver(tmp_path):
    """The build's training solves (serial, then two threads), driven by mpirecon's own
    command lines, here with the built programs on a small block: both write both slab
    meshes, and programs that cannot solve make the script fail, so the build falls back."""
    bin_dir = os.path.dirname(find_programs()[0])
    main = _training_script()["main"]
    assert main([bin_dir, str(tmp_path / "ok"), "--points", "20000"]) == 0
    for run in ("run-serial", "run-threads"):
        meshes = sorted(p.name for p in (tmp_path / "ok" / run).glob("mesh.ply.*.ply"))
        assert meshes == ["mesh.ply.0.ply", "mesh.ply.1.ply"], (run, meshes)
    assert main([str(tmp_path / "no-programs"), str(tmp_path / "bad"), "--points", "2000"]) == 1


class _EndsAfter:
    """A stand-in for a solver process: it has exited once ``seconds`` have passed."""

    def __init__(self, seconds: float):
        self.at = time.monotonic() + seconds

    def ended(self) -> bool:
        return time.monotonic() >= self.at


def test_between_polls_a_rank_naps_until_its_solver_processes_have_ended():
    """The solve's end is seen within a nap (10 ms), not at the next poll; with a process
    still running the nap lasts the poll's time; a rank without a server has None there."""
    began = time.monotonic()
    processes._nap([None, _EndsAfter(0.2), _EndsAfter(0.1)], 3.0)
    took = time.monotonic() - began
    assert 0.2 <= took < 1.0, took
    began = time.monotonic()
    processes._nap([_EndsAfter(60.0)], 0.3)
    took = time.monotonic() - began
    assert 0.3 <= took < 1.5, took
