"""The solver's processes on the ranks: the server on rank 0 and one client per rank for its
share of the slabs, spawned without copying the rank (parallel/spawn.py) as children that die
with their rank, with the rank's threads and the run's token, watched by every rank together (a
client or server that fails, clients that never connect, a solve past its deadline stop every
process on every rank), stopped, and measured (each one's peak memory and threads)."""

from __future__ import annotations

import collections
import logging
import os
import re
import resource
import secrets
import signal
import time
from dataclasses import dataclass, field

from ..errors import SolveFailed
from ..parallel import stopping
from ..parallel.collective import raise_if_any, wait_for_all
from ..parallel.spawn import Spawned, spawn
from ..surface.lattice import Lattice
from .phases import (
    client_partition_files,
    client_phases,
    client_slabs,
    client_step_peaks,
    server_phases,
)
from .programs import (
    PREFIX_ENV,
    REFUSED,
    TOKEN_ENV,
    client_command,
    load_balance_said,
    server_address,
    server_command,
    slab_files_said,
    slab_ranges,
)
from .slabmesh import slab_path
from .slabs import clients_of_rank, open_files_needed
from .weights import WEIGHTS_ENV

log = logging.getLogger(__name__)

LISTEN_SECONDS = 120   # the server must say where it listens within this

CONNECT_ENV = "MPIRECON_SOLVER_CONNECT_SECONDS"  # ... and see every client within this

STALL_ENV = "MPIRECON_SOLVER_STALL_SECONDS"  # the solver idle this long: stalled

IDLE_SHARE = 0.1       # ... idle: all its processes together under this share of one core

POLL_SECONDS = 0.25    # how often the ranks agree on the state of their processes

NAP_SECONDS = 0.01     # between polls, how often a rank looks whether its processes ended

SAY_SECONDS = 30       # how often rank 0 logs that the solve is still going

BUSY_SHARE = 0.1       # a thread with this share of the busiest one's CPU time computes


def _start(cmd, log_path: str, threads: int, token: str, extra_env=None) -> "_Child":
    """The solver's program, spawned without copying the rank (parallel/spawn.py: it dies with
    the rank and gets the hard open-file limit), its output in ``log_path``."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), **{TOKEN_ENV: token},
               **(extra_env or {}))
    return _Child(spawn(cmd, log_path=log_path, env=env), log_path)


class _Child:
    """A solver process, polled without blocking and followed while it runs: its own peak
    memory (VmHWM, sampled at each poll; its rusage when it ended before a sample), and the
    CPU time of each of its threads (/proc/PID/task: its busy threads are the ones that
    compute; the others wait on sockets or sample memory)."""

    def __init__(self, process: Spawned, log_path: str):
        self.process, self.log_path = process, log_path
        self.peak = 0          # bytes: the largest VmHWM seen
        self.cpu: dict[str, int] = {}  # thread id -> CPU ticks, as last seen
        self.stopped = False   # last seen stopped (state T: SIGSTOP, or a debugger)

    @property
    def threads(self) -> int:
        """Its busy threads: those with at least BUSY_SHARE of the busiest one's CPU time."""
        busiest = max(self.cpu.values(), default=0)
        return sum(1 for t in self.cpu.values() if busiest and t >= BUSY_SHARE * busiest)

    @property
    def code(self) -> int | None:
        return self.process.code

    def poll(self) -> int | None:
        """Its exit status, or None while it runs (then sampled)."""
        if not self.ended():
            self._sample()
        return self.process.code

    def ended(self) -> bool:
        """Whether it has exited: reaped if so, not sampled (cheap enough to ask often)."""
        if self.process.code is None and self.process.poll() is not None:
            self._reaped()
        return self.process.code is not None

    def kill(self, wait: bool = True) -> None:
        if self.poll() is None:
            self.process.kill(wait)
            if wait:
                self._reaped()

    def _reaped(self) -> None:
        if not self.peak and self.process.usage is not None:  # gone before a sample: rusage
            self.peak = self.process.usage.ru_maxrss * 1024

    @property
    def ticks(self) -> int:
        """CPU ticks of all its threads so far, as last seen."""
        return sum(self.cpu.values())

    def _sample(self) -> None:
        try:
            with open(f"/proc/{self.process.pid}/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        self.peak = max(self.peak, int(line.split()[1]) * 1024)
                        break
        except (OSError, ValueError):
            pass
        task = f"/proc/{self.process.pid}/task"
        try:
            tids = os.listdir(task)
        except OSError:
            return
        for tid in tids:
            try:
                with open(f"{task}/{tid}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            self.cpu[tid] = int(fields[11]) + int(fields[12])  # utime + stime
            if tid == str(self.process.pid):  # the main thread's state is the process's
                self.stopped = fields[0] in ("T", "t")


def _tail(path: str, chars: int | None = 2000) -> str:
    """The last ``chars`` characters of a log (None: all of it); empty if it cannot be read."""
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8", "replace")
    except OSError:
        return ""
    return text if chars is None else text[-chars:]


@dataclass
class SolveRun:
    """What the solve's processes did: each slab's partition range (from the server's whole
    log), the log's end, the connections the server refused, and per rank its client's slabs,
    peak memory (bytes) and busy threads, the server's peak (rank 0), what each slab's
    client logged of it (phases.client_slabs: its own and its padding's points, its nodes,
    and the rank whose client solved it), per rank its client's own peak in each of its
    steps (phases.client_step_peaks), what the server said of its load balance, the
    partition files all the clients made and read (phases.client_partition_files), the
    server's stages and steps (phases.server_phases) and who wrote the slab files."""

    slab_ranges: list[tuple[int, int]]
    server_log: str
    refused: int
    slabs_per_rank: list[int]
    client_peaks: list[int]
    client_threads: list[int]
    server_peak: int
    client_slabs: list[dict] = field(default_factory=list)
    client_step_peaks: list[dict] = field(default_factory=list)
    load_balance: dict | None = None  # programs.load_balance_said of the server's log
    partition_files_made: int = 0  # by all the clients' connections (phases.client_partition_files)
    partition_files_read: int = 0  # ... and read by their merges
    server_phases: list[dict] = field(default_factory=list)  # phases.server_phases of its log
    slab_files: dict | None = None  # programs.slab_files_said: who wrote the slab files

    def as_dict(self) -> dict:
        return {"slabs_per_rank": self.slabs_per_rank, "client_peak_rss_bytes": self.client_peaks,
                "client_threads": self.client_threads, "server_peak_rss_bytes": self.server_peak,
                "connections_refused": self.refused, "client_slabs": self.client_slabs,
                "client_step_peak_bytes": self.client_step_peaks,
                "server_load_balance": self.load_balance,
                "partition_files_made": self.partition_files_made,
                "partition_files_read": self.partition_files_read,
                "server_phases": self.server_phases, "slab_files": self.slab_files}


def solve(comm, programs, points: str, out: str, work: str, lattice: Lattice, config,
          threads: int, slabs: int, partition_depth: int, timeline=None,
          axis: int = 0, weights: str | None = None) -> SolveRun:
    """Collective: the server on rank 0 and one client per rank that solves its share of the
    ``slabs`` along ``axis`` (slabs.slab_axis; clients_of_rank; none on ranks past the slabs), one
    after the other, with the rank's threads, until each slab's mesh is written
    (slabmesh.slab_path). Every connection sends the run's token first (a random secret that rank 0
    makes and sends the ranks over MPI): the server drops any other and goes on waiting. The ranks
    agree every POLL_SECONDS on the state of their processes, so a client or server that fails (or a
    solve past --solve-timeout) stops every process on every rank and fails the run everywhere.
    ``weights``: on rank 0, a file of each partition's load-balance weight (weights.py), or None
    to balance by points alone."""
    server_exe, client_exe = programs
    rank, size = comm.Get_rank(), comm.Get_size()
    raise_if_any(comm, _files_refusal(partition_depth, threads,
                                      clients_of_rank(slabs, rank, size)))
    server_log = os.path.join(work, "server.log")
    server, address, token = _start_server(comm, server_exe, points, work, out, server_log,
                                           lattice, config.poisson, threads, slabs,
                                           partition_depth, axis, weights)
    mine = clients_of_rank(slabs, rank, size)
    client, cannot = None, ""
    client_log = os.path.join(work, f"client-{rank}.log")
    client_started = timeline.now() if timeline is not None else 0.0
    if mine:
        try:
            client = _start(client_command(client_exe, *address, slabs=mine,
                                           serial=threads == 1),
                            client_log, threads, token)
        except OSError as exc:  # reported in the agreed state below
            cannot = f"cannot start a client on rank {rank}: {exc}"
    if rank == 0:
        log.info("distributed Poisson: solving with %d slabs (2^%d partitions; server %s:%d)",
                 slabs, partition_depth, *address)
    try:
        _watch(comm, server, client, cannot, server_log, slabs, address, work,
               config.solve_timeout)
    finally:
        _stop([server, client])
    client_text = _tail(client_log, None) if client is not None else ""
    if client is not None and timeline is not None:  # the solver's phases in the timeline
        for span in client_phases(client_text, client_started):
            timeline.add(*span)
    run = _finished(comm, server, client, mine, server_log, out, work, slabs)
    mine_logged = [dict(s, rank=rank) for s in client_slabs(client_text)]
    run.client_slabs = sorted((s for part in comm.allgather(mine_logged) for s in part),
                              key=lambda s: s["slab"])
    run.client_step_peaks = comm.allgather(client_step_peaks(client_text))
    made, read = client_partition_files(client_text)
    run.partition_files_made, run.partition_files_read = comm.allreduce(made), comm.allreduce(read)
    return run


def _start_server(comm, server_exe, points, work, out, server_log, lattice, pc, threads,
                  slabs, partition_depth, axis, weights=None):
    """Collective: the server started on rank 0; (its process on rank 0, None elsewhere; its
    address and the run's token, everywhere), or its failure raised on every rank."""
    # one thread: the solver's own serial mode, in which its sums run in one order and two
    # runs give the same mesh (with OpenMP, even on one thread, a few triangles differ)
    server, error, address, token = None, None, None, None
    if comm.Get_rank() == 0:
        token = secrets.token_hex(16)
        try:  # the server coordinates and merges: one thread is its share of rank 0's
            server = _start(server_command(
                server_exe, points, work, out, slabs, depth=lattice.depth,
                partition_depth=partition_depth, samples_per_node=pc.samples_per_node,
                point_weight=pc.point_weight, base_depth=min(pc.full_depth, lattice.depth),
                linear_fit=pc.linear_fit, serial=threads == 1, axis=axis,
                address_prefix=os.environ.get(PREFIX_ENV)), server_log, 1, token,
                {WEIGHTS_ENV: weights} if weights else None)
            address = _wait_for_address(server, server_log)
        except Exception as exc:  # noqa: BLE001 - agreed on below
            error = exc if isinstance(exc, SolveFailed) else SolveFailed(
                f"cannot start the Poisson server: {exc}")
    address, token, error = comm.bcast((address, token, error), root=0)
    if error is not None:
        _stop([server])
        raise error
    return server, address, token


def _watch(comm, server, client, cannot, server_log, slabs, address, work, solve_timeout):
    """Collective: every POLL_SECONDS the ranks agree on their processes' states until every
    one is done; a failure, a stall, a stop signal or --solve-timeout anywhere raises on
    every rank (the caller stops the processes)."""
    rank = comm.Get_rank()
    deadline = time.monotonic() + solve_timeout if solve_timeout else None
    waiting = _ConnectionWatch(server_log, slabs, address) if rank == 0 else None
    started, said = time.monotonic(), time.monotonic()
    stalled = _StallWatch()
    with stopping.agreed():  # a stop signal ends the solve on every rank together
        while True:
            if rank == 0 and time.monotonic() - said >= SAY_SECONDS:
                said = time.monotonic()
                log.info("distributed Poisson: solving for %.0f s; the server says: %s",
                         said - started, _last_line(server_log))
            state = cannot or _state(rank, server, server_log, client, deadline)
            if state == "running" and waiting is not None:
                state = waiting.state()
            reports = comm.allgather((state, *_activity(rank, server, client),
                                      stopping.requested()))
            stopping.raise_if_requested([r[3] for r in reports])
            states = [r[0] for r in reports]
            failed = [s for s in states if s not in ("running", "done")]
            if not failed and "running" in states:
                failed = [f for f in [stalled.state(reports)] if f]
            if failed:
                failed = _every_failure(comm, failed, lambda: cannot or _state(
                    rank, server, server_log, client, deadline))
                raise SolveFailed(f"the distributed Poisson solve failed"
                                  f"{disk_note(work)}: {'; '.join(failed)}")
            if all(s == "done" for s in states):
                return
            _nap([server, client], POLL_SECONDS)
            wait_for_all(comm)  # asleep: a rank whose nap ended early waits for the others


def _nap(children, seconds: float) -> None:
    """Sleep ``seconds``, or less: until each of this rank's solver processes has exited (the
    solve's end, or a failure, is then agreed on at once, not up to a poll later)."""
    children = [c for c in children if c is not None]
    until = time.monotonic() + seconds
    while not all(c.ended() for c in children):
        left = until - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(NAP_SECONDS, left))


def _finished(comm, server, client, mine, server_log, out, work, slabs) -> SolveRun:
    """Collective: what the finished solve did (its slab ranges, each rank's slabs, peaks and
    threads), once rank 0 has checked that every slab's mesh is there."""
    rank = comm.Get_rank()
    ranges, refused, text, said = comm.bcast(_read_log(server_log) if rank == 0 else None,
                                             root=0)
    mine_done = comm.allgather((mine, client.peak if client else 0,
                                client.threads if client else 0))
    run = SolveRun(ranges, text, refused, [m for m, _, _ in mine_done],
                   [p for _, p, _ in mine_done], [t for _, _, t in mine_done],
                   comm.bcast(server.peak if server else 0, root=0), **said)
    missing = comm.bcast([i for i in range(slabs) if not os.path.exists(slab_path(out, i))]
                         if rank == 0 else None, root=0)
    if missing:
        raise SolveFailed(f"the distributed Poisson solve wrote no mesh for slab "
                          f"{missing[0]} (of {slabs}){disk_note(work)}: {text[-2000:]}")
    return run


def _read_log(path: str) -> tuple[list[tuple[int, int]], int, str, dict]:
    """Rank 0: the slab ranges, refused connections, its log's end and what it said of its
    load balance, its phases and the slab files (SolveRun's fields), from the server's whole
    log (the partition is near its start, and the log grows with the slabs)."""
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8", "replace")
    except OSError:
        text = ""
    said = {"load_balance": load_balance_said(text), "server_phases": server_phases(text),
            "slab_files": slab_files_said(text)}
    return slab_ranges(text), text.count(REFUSED), text[-(1 << 16):], said


def _files_refusal(partition_depth: int, threads: int, connections: int) -> SolveFailed | None:
    """A clear error, before anything starts, where this node's hard open-file limit is below
    what a client of ``connections`` slabs needs (slabs.open_files_needed): the solver would
    fail half-way."""
    needed = open_files_needed(partition_depth, threads, connections)
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard >= needed:
        return None
    return SolveFailed(f"the distributed solve's clients need {needed} open files (2^"
                       f"{partition_depth} partitions, {threads} threads), and this node's "
                       f"hard limit is {hard} (ulimit -Hn): raise it, or use fewer slabs "
                       "(--solver-slabs) or fewer --threads")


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
            raise SolveFailed(f"the Poisson server stopped ({server.code}) before "
                             f"listening{disk_note(log_path)}: {_tail(log_path)}")
        space = free_space(log_path)
        if space and space[1] < FULL_BYTES and not _tail(log_path, 1):  # no log: no address
            raise SolveFailed(f"the Poisson server cannot write its log{disk_note(log_path)}")
        time.sleep(0.05)
    raise SolveFailed(f"the Poisson server did not listen within {LISTEN_SECONDS} s"
                     f"{disk_note(log_path)}: {_tail(log_path)}")


class _ConnectionWatch:
    """Rank 0: a client that cannot reach the server retries for ever (a firewall, the wrong
    network), so the server must see every slab's connection (a client opens one per slab)
    within connect_seconds()."""

    def __init__(self, server_log: str, clients: int, address):
        self.log, self.clients, self.address = server_log, clients, address
        self.deadline = time.monotonic() + connect_seconds()
        self.connected = False

    def state(self) -> str:
        if self.connected:
            return "running"
        text = _tail(self.log, 1 << 20)
        seen = text.count("Connected to process:")
        self.connected = seen >= self.clients
        if self.connected or time.monotonic() < self.deadline:
            return "running"
        host, port = self.address
        refused = text.count(REFUSED)
        strangers = (f"; it refused {refused} connection(s) without the run's token" if refused
                     else "")
        return (f"{seen} of {self.clients} slab connections reached the server at {host}:{port} "
                f"within {connect_seconds():g} s{strangers} (the nodes must reach rank 0's "
                f"node over TCP; on several networks set {PREFIX_ENV} to the one they share)")


def _activity(rank, server, client) -> tuple[int, str]:
    """This rank's solver processes: their CPU ticks so far, and which are stopped."""
    ticks, stopped = 0, []
    for name, proc in (("the server", server), (f"the client on rank {rank}", client)):
        if proc is not None:
            ticks += proc.ticks
            if proc.stopped and proc.code is None:
                stopped.append(name)
    return ticks, " and ".join(stopped)


class _StallWatch:
    """On every rank alike: the solve has stalled when the solver's processes on all ranks
    together have used less than IDLE_SHARE of one core over the last stall_seconds() (a
    process stopped with SIGSTOP or hung: the others then wait on it, their network loops
    taking a few ticks a second). The window is counted in polls, so a job that the scheduler
    suspends as a whole (the ranks stopped too) does not count its suspension."""

    def __init__(self):
        self.limit = max(1, round(stall_seconds() / POLL_SECONDS))
        self.budget = IDLE_SHARE * self.limit * POLL_SECONDS * os.sysconf("SC_CLK_TCK")
        self.history: collections.deque[int] = collections.deque(maxlen=self.limit + 1)

    def state(self, reports) -> str | None:
        self.history.append(sum(r[1] for r in reports))
        if len(self.history) <= self.limit or self.history[-1] - self.history[0] >= self.budget:
            return None
        stopped = [r[2] for r in reports if r[2]]
        why = (f"{' and '.join(stopped)} {'is' if len(stopped) == 1 else 'are'} stopped "
               "(SIGSTOP, or a debugger)" if stopped else "a process hangs")
        return (f"the solver's processes have not computed for {stall_seconds():g} s (under "
                f"{IDLE_SHARE:.0%} of one core together; {STALL_ENV}): {why}")


def stall_seconds() -> float:
    """How long the solver's processes may all be idle: $MPIRECON_SOLVER_STALL_SECONDS or
    300."""
    try:
        return float(os.environ.get(STALL_ENV, "300"))
    except ValueError:
        return 300.0


FULL_BYTES = 1 << 20    # a file system with less than this free is full


def free_space(path: str) -> tuple[str, float, float] | None:
    """(directory, bytes free, bytes in all) of the file system of ``path`` (a file or a
    directory); None where the system does not say."""
    folder = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    return folder, st.f_bavail * st.f_frsize, st.f_blocks * st.f_frsize


def disk_note(path: str) -> str:
    """' (DIR: N MB free of M MB)', or ' (DIR is full: ...)' under FULL_BYTES free: for the
    solver's failures, since a full disk makes its programs abort or fall silent without
    saying why."""
    space = free_space(path)
    if space is None:
        return ""
    folder, free, total = space
    if free >= FULL_BYTES:
        return f" ({folder}: {free / 1e6:,.0f} MB free of {total / 1e6:,.0f} MB)"
    return (f" ({folder} is full, {free / 1e6:.1f} MB free of {total / 1e6:,.0f} MB: give "
            "--solver-dir a directory with room for the points file and the solver's meshes)")


def connect_seconds() -> float:
    """How long the clients may take to connect: $MPIRECON_SOLVER_CONNECT_SECONDS or 120."""
    try:
        return float(os.environ.get(CONNECT_ENV, "120"))
    except ValueError:
        return 120.0


def _state(rank, server, server_log, client, deadline) -> str:
    """'running', 'done', or what went wrong, for this rank's processes (the server, on rank
    0, and its client, if it has one)."""
    if deadline is not None and time.monotonic() > deadline:
        return "past --solve-timeout"
    code = client.poll() if client is not None else 0
    scode = server.poll() if server is not None else 0
    # both failed: both said, the client first (a killed client takes the server with it,
    # and the first line is what a fall-back logs), the server's own words after it
    failed = ([f"the client on rank {rank} exited with {code}: {_tail(client.log_path)}"]
              if code not in (None, 0) else [])
    if scode not in (None, 0):
        failed.append(f"the server exited with {scode}: {_tail(server_log)}")
    if failed:
        return "; ".join(failed)
    return "running" if code is None or scode is None else "done"


def _every_failure(comm, seen: list[str], state) -> list[str]:
    """Collective: every failure of the solver's processes, looked at once more a poll after
    the first was seen (``state()``: this rank's, as _state says), a process killed by a
    signal other than an abort first. One process's death ends the others (the server aborts
    when a client's connection breaks), and the ranks look at their processes at different
    moments: the first failure seen need not be the cause."""
    time.sleep(POLL_SECONDS)
    again = [s for s in comm.allgather(state()) if s not in ("running", "done")]
    every = list(dict.fromkeys(seen + again))

    def killed(message: str) -> bool:
        code = re.search(r"exited with (-\d+)", message)
        return code is not None and int(code.group(1)) != -signal.SIGABRT

    return sorted(every, key=lambda message: not killed(message))


def _stop(processes) -> None:
    """Every process killed at once, then reaped (a process of gigabytes takes a moment to
    go, and a job told to stop has seconds left)."""
    running = [p for p in processes if p is not None]
    for proc in running:
        proc.kill(wait=False)
    for proc in running:
        proc.kill()
