"""The first program of every process a rank starts (parallel/spawn.py): it runs in a fresh
interpreter (``python -I -S launcher.py PARENT_PID -- PROGRAM ARGS...``, the standard library
only), readies the process and replaces itself with the program.

What it does before the program runs, which a rank cannot do for its child without running code
in a forked copy of itself:
- the process is killed when the rank dies (PR_SET_PDEATHSIG, kept across exec), and is never
  started at all when the rank died before (its parent is no longer PARENT_PID);
- the soft open-file limit is raised to the hard one (the solver's client opens up to a
  slab's padded partitions at once, and two files per thread);
- the signals that Python ignores (SIGPIPE, SIGXFSZ) get their default action back, as a
  program started from a shell has them;
- every file descriptor past stderr is closed: the rank's network and shared-memory
  descriptors (MPI's among them) never reach the program.
"""

import os
import resource
import signal
import sys

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError, ImportError):  # not Linux: the rank's kill is all there is
        pass


def _close_inherited() -> None:
    try:
        fds = [int(name) for name in os.listdir("/proc/self/fd")]
    except OSError:
        fds = range(3, 4096)
    for fd in fds:
        if fd > 2:
            try:
                os.close(fd)
            except OSError:
                pass


def main(argv) -> None:
    if len(argv) < 4 or argv[2] != "--":
        print("usage: launcher.py PARENT_PID -- PROGRAM [ARGS...]", file=sys.stderr)
        os._exit(2)
    parent, program = int(argv[1]), argv[3:]
    _die_with_parent()
    if os.getppid() != parent:  # the rank is gone already: the death signal came too late
        os._exit(1)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != hard:
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    for name in ("SIGPIPE", "SIGXFSZ"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)
    _close_inherited()
    try:
        os.execv(program[0], program)
    except OSError as exc:
        print(f"cannot start {program[0]}: {exc}", file=sys.stderr, flush=True)
        os._exit(127)


if __name__ == "__main__":
    main(sys.argv)
