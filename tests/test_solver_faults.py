"""Real faults of the default solve, with the real solver programs (issue 23): a client killed
mid-solve, the server killed, a client stopped (SIGSTOP), SIGTERM to mpirun. Each: the job ends
within a bounded time, no solver process is left, the solve's temporary directory is gone,
nothing that looks like a finished mesh is written, and the message says what happened;
--solver auto falls back to the chunk-by-chunk solve and gives the --solver open3d mesh."""

from __future__ import annotations

import glob
import os
import signal
import subprocess
import time

import pytest
from conftest import REPO, mpi_env
from procs import alive, session

PYTHON = os.path.join(REPO, ".venv", "bin", "python")
RUN = ["--grid", "2x2", "--depth", "9", "--threads", "1"]
SOLVERS = ("PoissonReconServer", "PoissonReconClient")

pytestmark = pytest.mark.slow


class Job:
    """``mpirun -n 2 mpirecon reconstruct`` started in the background, its solve directory
    and output in a folder of their own, and the solver processes it started."""

    def __init__(self, tmp_path, store, *flags, env=None):
        self.solve_dir, self.out_dir = tmp_path / "solve", tmp_path / "out"
        self.solve_dir.mkdir()
        self.out_dir.mkdir()
        self.mesh = str(self.out_dir / "m.ply")
        cmd = ["mpirun", "-n", "2", "--bind-to", "none", PYTHON, "-m", "mpirecon",
               "reconstruct", store, "-o", self.mesh, "--solver-dir", str(self.solve_dir),
               *RUN, *flags]
        self.log = open(tmp_path / "job.log", "w+")
        self.proc = subprocess.Popen(cmd, env=dict(mpi_env(), **(env or {})), stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self.seen: dict[int, str] = {}  # solver pid -> program

    def solver_processes(self) -> dict[int, str]:
        """The solver's processes now running in this job's session (mpirun leads it; every
        process it starts stays in it, orphans included)."""
        found = {pid: name for pid, name in session(self.proc.pid).items() if name in SOLVERS}
        self.seen.update(found)
        return found

    def wait_mid_solve(self, timeout=120) -> dict[int, str]:
        """Once every client is computing (its log shows its first [PROCESS] step)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            running = self.solver_processes()
            logs = glob.glob(str(self.solve_dir / ".mpirecon-solve-*" / "client-*.log"))
            if len(logs) == 2 and all("[PROCESS" in open(p).read() for p in logs):
                return running
            assert self.proc.poll() is None, self.output()
            time.sleep(0.1)
        raise AssertionError(f"the solve did not start within {timeout} s: {self.output()}")

    def kill_everything(self) -> None:
        """SIGKILL to every process of the job at once, as a scheduler's last word."""
        for pid in session(self.proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def finish(self, timeout=300) -> tuple[int, float]:
        started = time.monotonic()
        code = self.proc.wait(timeout)
        return code, time.monotonic() - started

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def check_clean(self):
        """No solver process left, no temporary directory or file left."""
        time.sleep(0.5)  # a process killed by its parent's death needs a moment to go
        assert self.solver_processes() == {}
        assert [p for p in self.seen if alive(p)] == []
        assert os.listdir(self.solve_dir) == []
        assert [n for n in os.listdir(self.out_dir) if ".tmp-" in n] == []


def _kill(pids: dict[int, str], program: str, sig) -> int:
    victim = min(pid for pid, name in pids.items() if name == program)
    os.kill(victim, sig)
    return victim


@pytest.fixture(scope="module")
def open3d_mesh(montpellier_store, tmp_path_factory):
    """The --solver open3d mesh of the same run: what a fallen-back run must give."""
    job = Job(tmp_path_factory.mktemp("open3d"), montpellier_store, "--solver", "open3d")
    code, _ = job.finish()
    assert code == 0, job.output()[-3000:]
    return open(job.mesh, "rb").read()


def test_a_client_killed_mid_solve_falls_back_to_the_open3d_mesh(
        montpellier_store, tmp_path, open3d_mesh):
    job = Job(tmp_path, montpellier_store)
    _kill(job.wait_mid_solve(), "PoissonReconClient", signal.SIGKILL)
    code, _ = job.finish()
    text = job.output()
    assert code == 0, text[-3000:]
    assert "exited with -9" in text and "solving the chunks one by one" in text, text[-3000:]
    assert open(job.mesh, "rb").read() == open3d_mesh
    job.check_clean()


def test_the_server_killed_fails_the_distributed_solve_cleanly(montpellier_store, tmp_path):
    job = Job(tmp_path, montpellier_store, "--solver", "distributed")
    _kill(job.wait_mid_solve(), "PoissonReconServer", signal.SIGKILL)
    code, seconds = job.finish()
    text = job.output()
    assert code == 3, text[-3000:]
    assert "the server exited with -9" in text
    assert seconds < 30
    assert not os.path.exists(job.mesh)
    job.check_clean()


def test_a_stopped_client_ends_the_solve_once_nothing_moves(montpellier_store, tmp_path):
    job = Job(tmp_path, montpellier_store, "--solver", "distributed",
              env={"MPIRECON_SOLVER_STALL_SECONDS": "6"})
    _kill(job.wait_mid_solve(), "PoissonReconClient", signal.SIGSTOP)
    code, seconds = job.finish()
    text = job.output()
    assert code == 3, text[-3000:]
    assert "the solver's processes have not computed for 6 s" in text
    assert "is stopped (SIGSTOP" in text, text[-3000:]
    assert seconds < 60  # the other client may finish its step first: then nothing moves
    assert not os.path.exists(job.mesh)
    job.check_clean()


def test_sigterm_to_mpirun_stops_every_rank_and_removes_the_temporary_files(
        montpellier_store, tmp_path):
    job = Job(tmp_path, montpellier_store)
    job.wait_mid_solve()
    job.proc.send_signal(signal.SIGTERM)
    code, seconds = job.finish(timeout=60)
    text = job.output()
    assert code != 0
    for rank in (0, 1):
        assert f"rank {rank}: stopped by SIGTERM; temporary files removed" in text, text[-3000:]
    assert seconds < 30
    assert not os.path.exists(job.mesh)
    job.check_clean()


def test_what_a_killed_job_left_is_removed_by_the_next_run(montpellier_store, tmp_path):
    first = tmp_path / "first"
    first.mkdir()
    job = Job(first, montpellier_store)
    job.wait_mid_solve()
    job.kill_everything()
    job.finish(timeout=60)
    deadline = time.monotonic() + 30  # the killed processes take a moment to go
    while session(job.proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert job.solver_processes() == {}
    # SIGKILL: no cleanup. The solve's directory, and each rank's directory of the cuts that
    # wait on disk (run/stages.py: "held")
    left = sorted(os.listdir(job.solve_dir))
    assert [n for n in left if n.startswith(".mpirecon-solve-")], left
    assert all(n.startswith((".mpirecon-solve-", ".mpirecon-held-")) for n in left), left
    again = subprocess.run(
        ["mpirun", "-n", "2", "--bind-to", "none", PYTHON, "-m", "mpirecon", "reconstruct",
         montpellier_store, "-o", job.mesh, "--solver-dir", str(job.solve_dir), *RUN],
        env=mpi_env(), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    said = f"removed what a killed run left in {job.solve_dir}: "
    removed = sorted(name for line in again.stderr.splitlines() if said in line
                     for name in line.split(said, 1)[1].split(", "))
    assert removed == left, again.stderr[-3000:]  # each by one rank of the node
    assert os.listdir(job.solve_dir) == []
