"""Stage 1 by one distributed screened Poisson solve (``--solver distributed``).

Open3D's Poisson solves each chunk on its own, and two independent solves disagree near their
seam by about a cell wherever one looks (docs/seams.md). Here all ranks solve one Poisson
problem together, with Kazhdan and Hoppe's distributed solver (PoissonReconServer on rank 0,
one PoissonReconClient per rank; slabs along x kept consistent by the solver itself):

    every rank: its chunks' points (core boxes only, so each point once) with normals
                estimated over the padded box -> one points file (MPI-IO, chunk after chunk
                in id order, whichever rank holds them) in a temporary directory that all
                ranks see
    rank 0: the server; the ranks in turn: one client per slab -> one mesh of the whole extent
    every rank: each chunk's surface is that mesh cut to the chunk's padded box, with the
                densities, the support trim and the colours of its points

Stage 2 (finish_shared) trims with the one density threshold like any chunk, then keeps the
triangles whose centroid lies in the core box, whole; the vertices two chunks share are the
one mesh's own, and the merge makes them one vertex again (weld.shared_vertex_reps).

The number of slabs is the number of ranks (at most the solver's 32 partitions that the data
spans along x), or --solver-slabs. The points file does not depend on which rank holds which
chunk, so with --solver-slabs the solve is the same on any number of ranks, and with one
thread per rank (the solver's serial mode) so is the mesh, to the byte.

The solver's cube is the run's lattice cube (two anchor points at its corners, --scale 1), so
its finest cells are those that Open3D's chunks use. Its positions are float32 relative to
that cube's corner (about a millimetre 10 km from it). A failed or lost client loses the
whole solve: the run fails on every rank (no per-chunk failure, resume or chunk jobs).
"""

from __future__ import annotations

import ctypes
import logging
import os
import resource
import shutil
import signal
import subprocess
import tempfile
import time

import numpy as np
from scipy.spatial import cKDTree

from .chunk import (ChunkResult, ChunkSurface, chunk_normals, colours_of, refuse_collinear,
                    too_few_points, without_duplicates)
from .collective import raise_if_any
from .coverage import chunk_coverage, probe_points
from .errors import ChunkError, ConfigError, InputError
from .filters import apply_filters
from .grid import Box
from .mesh import Mesh, keep_triangles, manifold_triangles, used_vertices, vertex_normals
from .quality import edge_use_counts
from .progress import Progress
from .poissonrecon import (PARTITION_DEPTH, POINT_DTYPE, PREFIX_ENV, client_command, find_programs,
                           point_records, points_header, read_server_mesh, server_address,
                           server_command, slab_starts)
from .store import StoreReader
from .surface import Lattice, lattice_cube, lattice_margin, support_mask

log = logging.getLogger(__name__)


class SolveFailed(ChunkError):
    """The distributed solve itself failed (its processes, its files), not the data: raised
    on every rank alike; --solver auto then solves the chunks one by one instead."""

LISTEN_SECONDS = 120   # the server must say where it listens within this
CONNECT_ENV = "MPIRECON_SOLVER_CONNECT_SECONDS"  # ... and see every client within this
POLL_SECONDS = 0.25    # how often the ranks agree on the state of their processes
SAY_SECONDS = 30       # how often rank 0 logs that the solve is still going
WRITE_PIECE = 1 << 28  # bytes per MPI-IO write: no 2 GiB count limit


def choose_solver(comm, config, per_chunk_only: str | None):
    """Collective. What ``--solver auto`` (the default) means for this run: the distributed
    solve (seamless, docs/seams.md) where it can run, else Open3D's solves chunk by chunk:
    when the run keeps chunks one by one (``per_chunk_only`` says why: a work directory, chunk
    jobs) or the solver's programs are not found on every rank. Returns (the configuration
    with the solver named, what the report says: asked, used, why, and whether a failed
    distributed solve falls back to the chunk-by-chunk one). Other methods: unchanged, None."""
    import dataclasses

    from mpi4py import MPI

    asked = config.poisson.solver
    if config.method != "poisson":
        return config, None
    used, why = asked, "asked for"
    if asked == "auto":
        say = log.info
        if per_chunk_only:
            used, why = "open3d", per_chunk_only
        elif comm.allreduce(_programs_found(), op=MPI.LAND):
            used, why = "distributed", "one solve over all chunks: seamless"
        else:
            used, why = "open3d", ("PoissonRecon's programs are not built on every rank "
                                   "(scripts/build_poissonrecon.sh): the seams are not "
                                   "seamless")
            say = log.warning
        if comm.Get_rank() == 0:
            say("--solver auto: %s (%s)", used, why)
    choice = {"asked": asked, "used": used, "why": why,
              "falls_back": asked == "auto" and used == "distributed"}
    return dataclasses.replace(config, poisson=dataclasses.replace(config.poisson,
                                                                   solver=used)), choice


def _programs_found() -> bool:
    try:
        find_programs()
        return True
    except ConfigError:
        return False


def solver_lattice(bbox, cell: float, origin) -> Lattice:
    """The solver's cube: the lattice cube of the run's extent (as Open3D's chunks place
    theirs, on the lattice through ``origin`` with cells of ``cell``)."""
    lo, hi = np.asarray(bbox[:3], float), np.asarray(bbox[3:], float)
    extent = float(np.max(hi - lo))
    return lattice_cube(np.stack([lo, hi]), cell, origin, lattice_margin(extent, cell))


def anchor_records(lattice: Lattice) -> np.ndarray:
    """Two points at opposite corners of the cube: with --scale 1 the solver's cube is then
    exactly the lattice cube. The support trim removes the little surface they make."""
    corners = np.array([[0.0, 0.0, 0.0], [lattice.side] * 3])
    return point_records(corners, np.tile([0.0, 0.0, 1.0], (2, 1)))


def slab_count(config, n_ranks: int, bbox, lattice: Lattice) -> int:
    """How many slabs the solve cuts the cube into: --solver-slabs, or one per rank (each
    client costs a fixed ~265 MB besides its share of the problem, so more clients than ranks
    cost memory and time: docs/seams.md); at most the solver's partitions (1/2^PARTITION_DEPTH
    of the cube each) that the data spans along x, since a slab is a whole number of them."""
    step = lattice.side / 2 ** PARTITION_DEPTH
    first = np.floor((bbox[0] - lattice.corner[0]) / step)
    last = np.ceil((bbox[3] - lattice.corner[0]) / step)
    spanned = max(1, int(last - first))
    wanted = config.poisson.slabs if config.poisson.slabs is not None else n_ranks
    return max(1, min(wanted, spanned))


def slabs_of_rank(slabs: int, rank: int, size: int) -> list[int]:
    """The slabs whose clients this rank runs: every size-th, from its own rank on."""
    return list(range(rank, slabs, size))


def slab_boundaries_x(log_text: str, lattice: Lattice) -> list[float]:
    """x of the boundaries between the solver's slabs, from its log and its cube."""
    step = lattice.side / 2 ** PARTITION_DEPTH
    return [lattice.corner[0] + b * step for b in slab_starts(log_text)]


def distributed_surfaces(comm, meta, my_chunks, config, threads: int, cell: float, origin,
                         support: float, duplicates: float, store_corner, scratch: str,
                         notes: dict, t0: float):
    """Collective. This rank's chunks after stage 1: (empty results, surfaces, bytes read).
    ``notes`` receives the solve's figures (for the report). Raises the same error on every
    rank when any part fails."""
    error = None
    try:
        programs = find_programs()
    except Exception as exc:  # noqa: BLE001 - agreed on below
        error = exc
    raise_if_any(comm, error)
    lattice = solver_lattice(meta.bbox, cell, origin)
    corner = np.asarray(lattice.corner)
    work = _shared_temp_dir(comm, scratch)
    reader = StoreReader(meta, comm)
    try:
        started = time.perf_counter()
        records, empty, error = [], [], None
        try:
            records, empty, merged = _oriented_points(reader, my_chunks, config, threads,
                                                      store_corner, corner, meta, duplicates)
        except Exception as exc:  # noqa: BLE001 - agreed on below
            error = exc
        raise_if_any(comm, error)
        points = os.path.join(work, "points.ply")
        total = _write_points(comm, points, records, lattice)
        del records
        slabs = slab_count(config, comm.Get_size(), meta.bbox, lattice)
        normals_seconds = time.perf_counter() - started
        done = {r.chunk.id for r in empty}
        todo = [c for c in my_chunks if c.id not in done]
        if total == 0:  # nothing anywhere: every chunk is empty, no solve
            return empty, [], reader.bytes_read
        out = os.path.join(work, "mesh.ply")
        solve_start = time.perf_counter()
        server_log, solver_peak = _solve(comm, programs, points, out, work, lattice, config,
                                         threads, slabs)
        solve_seconds = time.perf_counter() - solve_start
        boundaries = slab_boundaries_x(server_log, lattice)
        notes["distributed_solve"] = {
            "points": total, "depth": lattice.depth, "cube_corner": list(lattice.corner),
            "cube_side": lattice.side, "slabs": slabs,
            "slab_boundaries_x": [round(x, 4) for x in boundaries],
            "seconds_points": round(normals_seconds, 3), "seconds_solve": round(solve_seconds, 3),
            "solver_peak_rss_bytes": int(solver_peak)}
        if comm.Get_rank() == 0:
            log.info("distributed Poisson: %d points, depth %d, %d slabs (boundaries at x = %s), "
                     "solved in %.1f s", total, lattice.depth, slabs,
                     ", ".join(f"{x:.2f}" for x in boundaries), solve_seconds)
        surfaces = []
        progress = Progress(comm, comm.allreduce(len(my_chunks)))
        for _ in empty:
            progress.chunk_done(0)
        try:
            surfaces = _cut_surfaces(out, reader, todo, config, corner, support, store_corner,
                                     meta, lattice, cell, t0, progress, merged)
        except Exception as exc:  # noqa: BLE001 - agreed on below
            error = exc
        finally:
            progress.finish()  # every rank, before the next collective
        raise_if_any(comm, error)
        chunk_results = empty + [s for s in surfaces if isinstance(s, ChunkResult)]
        return (chunk_results, [s for s in surfaces if isinstance(s, ChunkSurface)],
                reader.bytes_read)
    finally:
        reader.close()  # collective: reached on every rank, failed or not
        comm.Barrier()  # nobody reads the solver's files any more
        if comm.Get_rank() == 0:
            shutil.rmtree(work, ignore_errors=True)


def _shared_temp_dir(comm, scratch: str) -> str:
    """Collective: a new directory under ``scratch`` (which every rank must see), made by
    rank 0; checked to be visible on every rank."""
    made, error = None, None
    if comm.Get_rank() == 0:
        try:
            made = tempfile.mkdtemp(prefix=".mpirecon-solve-", dir=scratch)
        except OSError as exc:
            error = SolveFailed(f"{scratch}: cannot make the distributed solve's temporary "
                               f"directory there: {exc}")
    made, error = comm.bcast((made, error), root=0)
    if error is not None:
        raise error
    seen = None if os.path.isdir(made) else SolveFailed(
        f"{made}: the distributed solve's temporary directory is not visible on this rank; "
        "give --solver-dir a directory that all nodes share")
    try:
        raise_if_any(comm, seen)
    except SolveFailed:
        if comm.Get_rank() == 0:
            shutil.rmtree(made, ignore_errors=True)
        raise
    return made


def _read_chunk(reader, chunk, config, store_corner):
    return apply_filters(reader.read_box(chunk.padded), config.filters, store_corner)


def _oriented_points(reader, my_chunks, config, threads, store_corner, corner, meta,
                     duplicates: float):
    """This rank's points as solver records, {chunk id: records} (each chunk's core points,
    without their duplicates, with normals estimated over its padded box so that both sides
    of a seam see the same neighbourhoods), the chunks too sparse (or degenerate) to mesh,
    and {chunk id: duplicates left out}."""
    records, empty, merged = {}, [], {}
    with_colours = meta.rgb_max > 0 and "rgb" in meta.attributes
    for chunk in my_chunks:
        cloud = _read_chunk(reader, chunk, config, store_corner)
        sparse = too_few_points(chunk, cloud, config, with_colours)
        if sparse is not None:
            empty.append(sparse)
            continue
        try:  # what no solve can mesh fails this chunk, as with the chunk-by-chunk solver
            refuse_collinear(cloud.xyz)
        except ChunkError as exc:
            if config.on_chunk_error == "fail":
                raise ChunkError(f"chunk {chunk.id} (core box {chunk.core.as_list()}): "
                                 f"{exc}") from None
            log.error("chunk %d failed: %s", chunk.id, exc)
            empty.append(ChunkResult(chunk, Mesh.empty(with_colours), "failed", 0,
                                     len(cloud), 0.0, message=str(exc)))
            continue
        cloud, merged[chunk.id] = without_duplicates(chunk, cloud, config, duplicates,
                                                     with_colours)
        if isinstance(cloud, ChunkResult):
            empty.append(cloud)
            continue
        normals = chunk_normals(cloud, config, threads)
        core = chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1])
        records[chunk.id] = point_records(cloud.xyz[core] - corner, normals[core])
    return records, empty, merged


def point_offsets(counts: dict[int, int], anchors: int = 2) -> dict[int, int]:
    """Where each chunk's records begin in the points file (in records): the anchors first,
    then the chunks in id order, so that the file does not depend on which rank holds which."""
    offsets, at = {}, anchors
    for chunk_id in sorted(counts):
        offsets[chunk_id], at = at, at + counts[chunk_id]
    return offsets


def _write_points(comm, path: str, records: dict, lattice: Lattice) -> int:
    """Collective: every rank's records into one PLY, the anchors then each chunk's in id
    order (point_offsets), by MPI-IO. Returns the number of data points."""
    from mpi4py import MPI

    counts = {}
    for part in comm.allgather({cid: len(r) for cid, r in records.items()}):
        counts.update(part)
    offsets = point_offsets(counts)
    total = sum(counts.values())
    header = points_header(total + 2)
    size = POINT_DTYPE.itemsize
    pieces = [(offsets[cid], r) for cid, r in records.items()]
    if comm.Get_rank() == 0:
        pieces.insert(0, (0, anchor_records(lattice)))
    error = None
    fh = MPI.File.Open(comm, path, MPI.MODE_WRONLY | MPI.MODE_CREATE)
    try:
        if comm.Get_rank() == 0:
            fh.Write_at(0, np.frombuffer(header, np.uint8))
        for first, part in pieces:
            raw = np.ascontiguousarray(part).view(np.uint8).reshape(-1)
            offset = len(header) + first * size
            for start in range(0, len(raw), WRITE_PIECE):
                fh.Write_at(offset + start, raw[start:start + WRITE_PIECE])
    except Exception as exc:  # noqa: BLE001 - agreed on below
        error = SolveFailed(f"{path}: cannot write the points for the distributed solve: {exc}")
    finally:
        fh.Close()  # collective
    raise_if_any(comm, error)
    return total


def _die_with_parent() -> None:
    """In the child: killed when the rank that started it dies (mpirun killing a job must
    not leave solver processes behind). Linux only; elsewhere a no-op."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _start(cmd, log_path: str, threads: int):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    with open(log_path, "wb") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)


def _tail(path: str, chars: int = 2000) -> str:
    try:
        with open(path, "rb") as fh:
            return fh.read().decode("utf-8", "replace")[-chars:]
    except OSError:
        return ""


def _solve(comm, programs, points: str, out: str, work: str, lattice: Lattice, config,
           threads: int, slabs: int) -> tuple[str, int]:
    """Collective: the server on rank 0 and one client per slab, the ranks taking them in
    turn (slabs_of_rank), until the server has written ``out``; returns the server's log and
    the largest solver process's peak memory (bytes). The ranks agree every POLL_SECONDS on
    the state of their processes, so a client or server that fails (or a solve past
    --chunk-timeout) stops every process on every rank and fails the run everywhere. A
    rank's threads are shared among its clients."""
    from mpi4py import MPI

    server_exe, client_exe = programs
    rank = comm.Get_rank()
    # one thread: the solver's own serial mode, in which its sums run in one order and two
    # runs give the same mesh (with OpenMP, even on one thread, a few triangles differ)
    server, error, address = None, None, None
    server_log = os.path.join(work, "server.log")
    pc = config.poisson
    if rank == 0:
        try:
            server = _start(server_command(
                server_exe, points, work, out, slabs, depth=lattice.depth,
                samples_per_node=pc.samples_per_node, point_weight=pc.point_weight,
                base_depth=min(pc.full_depth, lattice.depth), linear_fit=pc.linear_fit,
                serial=threads == 1, address_prefix=os.environ.get(PREFIX_ENV)),
                server_log, threads)
            address = _wait_for_address(server, server_log)
        except Exception as exc:  # noqa: BLE001 - agreed on below
            error = exc if isinstance(exc, SolveFailed) else SolveFailed(
                f"cannot start the Poisson server: {exc}")
    address, error = comm.bcast((address, error), root=0)
    if error is not None:
        _stop([server])
        raise error
    mine = slabs_of_rank(slabs, rank, comm.Get_size())
    clients, cannot = [], ""
    for k in mine:
        log_path = os.path.join(work, f"client-{k}.log")
        try:
            clients.append((_start(client_command(client_exe, *address, serial=threads == 1),
                                   log_path, max(1, threads // len(mine))), log_path))
        except OSError as exc:  # reported in the agreed state below
            cannot = f"cannot start a client on rank {rank}: {exc}"
            break
    processes = [server] + [c for c, _ in clients]
    deadline = time.monotonic() + config.chunk_timeout if config.chunk_timeout else None
    waiting = _ConnectionWatch(server_log, slabs, address) if rank == 0 else None
    started, said = time.monotonic(), time.monotonic()
    if rank == 0:
        log.info("distributed Poisson: solving with %d slabs (server %s:%d)", slabs, *address)
    try:
        while True:
            if rank == 0 and time.monotonic() - said >= SAY_SECONDS:
                said = time.monotonic()
                log.info("distributed Poisson: solving for %.0f s; the server says: %s",
                         said - started, _last_line(server_log))
            state = cannot or _state(rank, server, server_log, clients, deadline)
            if state == "running" and waiting is not None:
                state = waiting.state()
            states = comm.allgather(state)
            failed = [s for s in states if s not in ("running", "done")]
            if failed:
                raise SolveFailed(f"the distributed Poisson solve failed: {failed[0]}")
            if all(s == "done" for s in states):
                break
            time.sleep(POLL_SECONDS)
    finally:
        _stop(processes)
    # the solver's memory is not the ranks': the largest process it ran, over all ranks
    solver_peak = comm.allreduce(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024,
                                 op=MPI.MAX)
    text = comm.bcast(_tail(server_log, 1 << 20) if rank == 0 else None, root=0)
    missing = comm.bcast(rank == 0 and not os.path.exists(out), root=0)
    if missing:
        raise SolveFailed(f"the distributed Poisson solve wrote no mesh: {text[-2000:]}")
    return text, solver_peak


def _last_line(path: str) -> str:
    lines = [ln.strip() for ln in _tail(path, 4000).splitlines() if ln.strip()]
    return lines[-1][:160] if lines else "(nothing yet)"


def _wait_for_address(server, log_path: str) -> tuple[str, int]:
    deadline = time.monotonic() + LISTEN_SECONDS
    while time.monotonic() < deadline:
        found = server_address(_tail(log_path, 1 << 16))
        if found:
            return found
        if server.poll() is not None:
            raise SolveFailed(f"the Poisson server stopped ({server.returncode}) before "
                             f"listening: {_tail(log_path)}")
        time.sleep(0.05)
    raise SolveFailed(f"the Poisson server did not listen within {LISTEN_SECONDS} s: "
                     f"{_tail(log_path)}")


class _ConnectionWatch:
    """Rank 0: a client that cannot reach the server retries for ever (a firewall, the wrong
    network), so the server must see every client connect within connect_seconds()."""

    def __init__(self, server_log: str, clients: int, address):
        self.log, self.clients, self.address = server_log, clients, address
        self.deadline = time.monotonic() + connect_seconds()
        self.connected = False

    def state(self) -> str:
        if self.connected:
            return "running"
        seen = _tail(self.log, 1 << 20).count("Connected to process:")
        self.connected = seen >= self.clients
        if self.connected or time.monotonic() < self.deadline:
            return "running"
        host, port = self.address
        return (f"{seen} of {self.clients} clients reached the server at {host}:{port} within "
                f"{connect_seconds():g} s (the nodes must reach rank 0's node over TCP; on "
                f"several networks set {PREFIX_ENV} to the one they share)")


def connect_seconds() -> float:
    """How long the clients may take to connect: $MPIRECON_SOLVER_CONNECT_SECONDS or 120."""
    try:
        return float(os.environ.get(CONNECT_ENV, "120"))
    except ValueError:
        return 120.0


def _state(rank, server, server_log, clients, deadline) -> str:
    """'running', 'done', or what went wrong, for this rank's processes (the server, on rank
    0, and the (process, log) of each of its clients)."""
    if deadline is not None and time.monotonic() > deadline:
        return "past --chunk-timeout"
    codes = [client.poll() for client, _ in clients]
    for code, (_, log_path) in zip(codes, clients):
        if code not in (None, 0):
            return f"a client on rank {rank} exited with {code}: {_tail(log_path)}"
    if server is not None:
        scode = server.poll()
        if scode not in (None, 0):
            return f"the server exited with {scode}: {_tail(server_log)}"
        if scode is None:
            return "running"
    return "running" if None in codes else "done"


def _stop(processes) -> None:
    for proc in processes:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def _cut_surfaces(path, reader, chunks, config, corner, support, store_corner, meta,
                  lattice, cell, t0, progress, merged):
    """Each chunk's surface: the solver's mesh cut to its padded box (vertex order kept, so
    two chunks cut an edge they share alike), with its densities, the vertices within the
    support radius of its points, and the colours of the nearest points. ``merged``: the
    duplicates each chunk left out of the solve (for the report)."""
    try:
        vertices, densities, triangles = read_server_mesh(path)
    except InputError as exc:
        raise SolveFailed(f"the distributed Poisson solve's mesh: {exc}") from None
    x = vertices[:, 0].astype(np.float64) + corner[0]
    y = vertices[:, 1].astype(np.float64) + corner[1]
    out = []
    for chunk in chunks:
        began = time.perf_counter()
        cloud = _read_chunk(reader, chunk, config, store_corner)
        inside = chunk.padded.contains(x, y)
        tri = triangles[inside[triangles].all(axis=1)] if len(triangles) else triangles
        core = chunk.core.contains(cloud.xyz[:, 0], cloud.xyz[:, 1])
        points = int(core.sum())
        if len(tri) == 0:
            out.append(ChunkResult(chunk, Mesh.empty(meta.rgb_max > 0 and "rgb" in
                                                     meta.attributes), "empty", points,
                                   len(cloud), time.perf_counter() - began,
                                   message="the solve's surface does not reach this chunk"))
            progress.chunk_done(len(cloud))
            continue
        mesh, density, ids = cut_triangles(vertices, densities, tri, corner)
        mesh.colors = _colours(mesh.vertices, cloud, meta.rgb_max)
        keep = support_mask(mesh.vertices, cloud.xyz[:, :2], support)
        counted = chunk.core.contains(mesh.vertices[:, 0], mesh.vertices[:, 1])
        surface = ChunkSurface(chunk, mesh, density, keep, points, len(cloud),
                               time.perf_counter() - began,
                               {"depth": lattice.depth, "support_radius": float(support),
                                "cell": float(cell), "extent_xy": tuple(meta.bbox_xy),
                                "duplicates_merged": merged.get(chunk.id, 0)},
                               counted=counted, ids=ids, probes=probe_points(cloud.xyz[core]))
        surface.started = began - t0
        out.append(surface)
        progress.chunk_done(len(cloud))
    return out


def cut_triangles(vertices, densities, triangles, corner):
    """The part of the shared mesh made of ``triangles``: its vertices in their order in the
    shared mesh (float64, ``corner`` added back), its densities, and each vertex's index in
    the shared mesh."""
    used, index = used_vertices(len(vertices), triangles)
    xyz = np.asarray(vertices[used], dtype=np.float64) + np.asarray(corner, dtype=np.float64)
    return (Mesh(xyz, index[triangles].astype(np.int64)),
            np.asarray(densities[used], dtype=np.float64), np.flatnonzero(used))


def _colours(xyz: np.ndarray, cloud, rgb_max: int) -> np.ndarray | None:
    """The colour of each vertex's nearest input point (the distributed solver carries no
    colours itself)."""
    colours = colours_of(cloud, rgb_max)
    if colours is None or len(cloud) == 0:
        return None
    _, nearest = cKDTree(cloud.xyz).query(xyz, k=1)
    return np.clip(np.rint(colours[nearest] * 255), 0, 255).astype(np.uint8)


def finish_shared(surface: ChunkSurface, config, threshold: float) -> ChunkResult:
    """Stage 2 of a surface cut from the shared mesh: trimmed as finish_chunk trims (density,
    support, then edges with more than two triangles), then the triangles whose centroid lies
    in the core box, whole (at the run's outer sides only those wholly inside them): every
    triangle of the shared mesh goes to one chunk, and the vertices at the cut are the shared
    mesh's own, which the merge makes one (weld.shared_vertex_reps). Normals are taken before
    the cut, over the padded box, so a vertex at the cut has the same normal in both chunks."""
    start = time.perf_counter()
    chunk, mesh = surface.chunk, surface.mesh
    alive = (surface.densities >= threshold) & surface.keep
    tri = mesh.triangles[alive[mesh.triangles].all(axis=1)]
    manifold = manifold_triangles(mesh.vertices, tri)
    tri = tri[manifold]
    normals = vertex_normals(mesh.vertices, tri)
    centroid = mesh.vertices[tri].mean(axis=1)
    mine = chunk.core.contains(centroid[:, 0], centroid[:, 1])
    extent = surface.details.get("extent_xy")
    if extent is not None:  # the run's outer sides: nothing past them (whole triangles)
        inside = Box(*extent, closed_x=True, closed_y=True).contains(mesh.vertices[:, 0],
                                                                     mesh.vertices[:, 1])
        mine &= inside[tri].all(axis=1)
    cut = keep_triangles(Mesh(mesh.vertices, tri, mesh.colors, normals), mine)
    coverage = chunk_coverage(cut.vertices, surface.probes, surface.details.get("cell"))
    used, _ = used_vertices(mesh.n_vertices, tri[mine])  # which of the shared mesh's ids
    # a vertex that another chunk's triangles use too lies on an open edge of this part (the
    # fan around it changes hands at such an edge); the data's own borders come along, and
    # simply find no partner
    edges, uses = edge_use_counts(cut.triangles)
    shared = np.unique(edges[uses == 1])
    seconds = surface.seconds + time.perf_counter() - start
    log.info("chunk %d: %d points read, poisson (distributed), %d triangles, %.1f s", chunk.id,
             surface.points_read, cut.n_triangles, seconds)
    details = surface.details
    return ChunkResult(chunk, cut, "done" if cut.n_triangles else "empty", surface.points,
                       surface.points_read, seconds, depth=details.get("depth"),
                       support_radius=details.get("support_radius"),
                       density_threshold=float(threshold), cell_width=details.get("cell"),
                       parameters={"non_manifold_triangles_removed": int((~manifold).sum()),
                                   "duplicates_merged": details.get("duplicates_merged", 0)},
                       started=surface.started, surface_seconds=surface.seconds,
                       shared=(shared, surface.ids[used][shared]), coverage=coverage)
