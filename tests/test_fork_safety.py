"""No rank ever forks (issue 23): the solver's processes and the --chunk-timeout children are
spawned (posix_spawn: a clone that shares the rank's memory and execs at once), shown with
strace on real runs; and what the launcher does in the spawned process is checked on its own."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from conftest import REPO, mpi_env
from forktrace import creations_by, processes_where, read_trace, run_traced
from procs import alive

from mpirecon.parallel.spawn import spawn

PYTHON = os.path.join(REPO, ".venv", "bin", "python")
RUN = ["--grid", "2x2", "--depth", "7", "--threads", "1", "-q"]


def is_rank(argv) -> bool:
    return argv[1:3] == ["-m", "mpirecon"]


def traced_run(tmp_path, args, n=2):
    assert shutil.which("strace"), "strace is needed (scripts/bootstrap.sh installs it)"
    prefix = str(tmp_path / "trace" / "t")
    cmd = ["mpirun", "-n", str(n), "--bind-to", "none", PYTHON, "-m", "mpirecon", *args]
    proc = run_traced(cmd, prefix, env=mpi_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return read_trace(prefix)


def check_no_rank_forks(tasks, n):
    ranks = processes_where(tasks, is_rank)
    assert len(ranks) == n, sorted(t.argv[:4] for t in tasks.values() if t.argv)
    made = list(creations_by(tasks, ranks))
    forks = [(tid, call, tasks[child].argv[:3]) for tid, call, child, copies in made if copies]
    assert forks == []
    for _, _, child, _ in made:  # each spawned child's first process call is its exec
        assert tasks[child].first_call == "execve", (child, tasks[child].first_call)
    return [tasks[child].argv for _, _, child, _ in made]


@pytest.mark.slow
def test_the_default_solve_spawns_and_never_forks_a_rank(montpellier_store, tmp_path):
    tasks = traced_run(tmp_path, ["reconstruct", montpellier_store, "-o",
                                  str(tmp_path / "m.ply"), *RUN])
    started = check_no_rank_forks(tasks, 2)
    programs = [os.path.basename(argv[0]) for argv in started]
    assert programs.count("PoissonReconServer") == 1, programs
    assert programs.count("PoissonReconClient") == 2, programs


@pytest.mark.slow
def test_chunk_timeout_children_are_spawned_interpreters(montpellier_store, tmp_path):
    tasks = traced_run(tmp_path, ["reconstruct", montpellier_store, "-o",
                                  str(tmp_path / "m.ply"), "--solver", "open3d",
                                  "--chunk-timeout", "300", *RUN])
    started = check_no_rank_forks(tasks, 2)
    children = [argv for argv in started if argv[1:3] == ["-m", "mpirecon.run.timelimit"]]
    assert len(children) == 4, started  # one per chunk of the 2x2 grid


def test_the_trace_reader_sees_a_fork(tmp_path):
    """The checks above are not vacuous: a Python process that forks is caught."""
    prefix = str(tmp_path / "trace" / "t")
    code = "import os, subprocess\nsubprocess.run(['/bin/true'])\npid = os.fork()\n" \
           "os._exit(0) if pid == 0 else os.waitpid(pid, 0)\n"
    proc = run_traced([sys.executable, "-c", code], prefix, capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    tasks = read_trace(prefix)
    me = processes_where(tasks, lambda argv: argv[1:2] == ["-c"])
    made = list(creations_by(tasks, me))
    assert [copies for *_, copies in made] == [False, True]  # subprocess's vfork, then a fork


def test_a_spawned_program_dies_with_the_process_that_started_it(tmp_path):
    parent = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom mpirecon.parallel.spawn import spawn\n"
         "print(spawn(['/bin/sleep', '300']).pid, flush=True)\ntime.sleep(300)\n"],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    child = int(parent.stdout.readline())
    assert alive(child)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(child)


def test_a_spawned_program_gets_no_descriptors_and_the_hard_file_limit(tmp_path):
    import resource

    leak = os.open(os.devnull, os.O_RDONLY)
    os.set_inheritable(leak, True)  # as a C library's descriptor without close-on-exec
    log = str(tmp_path / "log")
    try:
        proc = spawn(["/bin/sh", "-c", "ulimit -Sn; grep SigIgn /proc/self/status; "
                      "ls /proc/self/fd"], log_path=log)
        assert proc.wait(30) == 0
    finally:
        os.close(leak)
    limit, _, ignored, *fds = open(log).read().split()
    hard = resource.getrlimit(resource.RLIMIT_NOFILE)[1]
    assert limit == ("unlimited" if hard == resource.RLIM_INFINITY else str(hard))
    assert int(ignored, 16) & (1 << (signal.SIGPIPE - 1)) == 0  # SIGPIPE not ignored (Python's)
    assert set(map(int, fds)) <= {0, 1, 2, 3}, fds  # 3: the directory ls reads, its own


def test_a_program_that_cannot_run_says_why(tmp_path):
    log = str(tmp_path / "log")
    proc = spawn([str(tmp_path / "no-such-solver")], log_path=log)
    assert proc.wait(30) == 127
    assert "cannot start" in open(log).read() and "no-such-solver" in open(log).read()


def test_a_killed_spawned_program_is_reaped():
    proc = spawn(["/bin/sleep", "300"])
    assert proc.wait(0.2) is None
    proc.kill()
    assert proc.code == -signal.SIGKILL and not alive(proc.pid)
