"""The solver's processes on the ranks: the server on rank 0 and the clients of each rank's
slabs, started as children that die with their rank, watched by every rank together (a client
or server that fails, clients that never connect, a solve past its deadline stop every process
on every rank), and stopped."""

from __future__ import annotations

import ctypes
import logging
import os
import resource
import signal
import subprocess
import time

from ..errors import SolveFailed
from ..surface.lattice import Lattice
from .programs import PREFIX_ENV, client_command, server_address, server_command
from .slabs import slabs_of_rank

log = logging.getLogger(__name__)

LISTEN_SECONDS = 120   # the server must say where it listens within this

CONNECT_ENV = "MPIRECON_SOLVER_CONNECT_SECONDS"  # ... and see every client within this

POLL_SECONDS = 0.25    # how often the ranks agree on the state of their processes

SAY_SECONDS = 30       # how often rank 0 logs that the solve is still going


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


def solve(comm, programs, points: str, out: str, work: str, lattice: Lattice, config,
           threads: int, slabs: int) -> tuple[str, int]:
    """Collective: the server on rank 0 and one client per slab, the ranks taking them in
    turn (slabs_of_rank), until the server has written ``out``; returns the server's log and
    the largest solver process's peak memory (bytes). The ranks agree every POLL_SECONDS on
    the state of their processes, so a client or server that fails (or a solve past
    --solve-timeout) stops every process on every rank and fails the run everywhere. A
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
    deadline = time.monotonic() + config.solve_timeout if config.solve_timeout else None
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
        return "past --solve-timeout"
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
