"""Processes started from a rank without ever copying the rank.

A rank's memory may be registered with the network (InfiniBand and other RDMA interconnects pin
the pages that MPI sends from and receives into). A fork() copies the rank's address space
copy-on-write: pages pinned for the network and shared with a child can corrupt later
transfers, which is why Open MPI warns about fork. So no rank forks: every process is created
with posix_spawn (glibc clones with CLONE_VM | CLONE_VFORK and the child calls exec at once, in
the rank's memory, which is never copied), and what must happen in the child before its
program runs is done by a small program of its own (launcher.py) in a fresh interpreter.

``spawn(program)`` -> a ``Spawned`` process, polled and killed by pid (its peak memory, for the
solver's processes, is sampled by the caller from /proc).
"""

from __future__ import annotations

import os
import signal
import sys
import time

LAUNCHER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "launcher.py")

# the signals a spawned program gets with their default action (Python ignores these two)
DEFAULT_SIGNALS = tuple(getattr(signal, n) for n in ("SIGPIPE", "SIGXFSZ") if hasattr(signal, n))


def python_executable() -> str:
    """The interpreter that runs this rank (the launcher and Python children need it)."""
    exe = sys.executable
    if not exe or not os.access(exe, os.X_OK):
        raise OSError("this Python does not know its own interpreter (sys.executable is "
                      f"{exe!r}): cannot start a process without forking the rank")
    return exe


class Spawned:
    """A process started by spawn(): its pid, its exit status once reaped (``code``, as
    subprocess gives it: negative for a signal) and its resource usage then (``usage``)."""

    def __init__(self, pid: int):
        self.pid = pid
        self.code: int | None = None
        self.usage = None

    def poll(self) -> int | None:
        """Its exit status, or None while it runs (never blocks)."""
        if self.code is None:
            pid, status, usage = os.wait4(self.pid, os.WNOHANG)
            if pid:
                self._reaped(status, usage)
        return self.code

    def wait(self, timeout: float | None = None, step: float = 0.05) -> int | None:
        """Its exit status once it ends, or None when ``timeout`` seconds pass first."""
        if timeout is None:
            if self.code is None:
                _, status, usage = os.wait4(self.pid, 0)
                self._reaped(status, usage)
            return self.code
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            time.sleep(min(step, left))
        return self.code

    def kill(self, wait: bool = True) -> None:
        """SIGKILL, and (``wait``) reaped: no zombie, no process left when this returns."""
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            if wait:
                self.wait()

    def _reaped(self, status, usage) -> None:
        self.code = os.waitstatus_to_exitcode(status)
        self.usage = usage


def spawn(program: list[str], *, log_path: str | None = None, env: dict | None = None
          ) -> Spawned:
    """``program`` started through the launcher with posix_spawn: it dies with this rank, has
    the hard open-file limit, no inherited descriptors but stdin (/dev/null), stdout and
    stderr (both to ``log_path`` when given, else this process's), and ``env`` (default: this
    process's). Raises OSError when the interpreter cannot be started; a program that cannot
    be executed ends with status 127 and says why in its log."""
    argv = [python_executable(), "-I", "-S", LAUNCHER, str(os.getpid()), "--", *program]
    actions = [(os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0)]
    if log_path is not None:
        actions += [(os.POSIX_SPAWN_OPEN, 1, log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
                     0o644), (os.POSIX_SPAWN_DUP2, 1, 2)]
    pid = os.posix_spawn(argv[0], argv, os.environ if env is None else env,
                         file_actions=actions, setsigdef=DEFAULT_SIGNALS, setsigmask=())
    return Spawned(pid)
