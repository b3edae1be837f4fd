"""Work directory, resume and independent chunk jobs, under mpirun -n 2 as child processes
(a rank that dies must not take pytest with it): a failed or killed run resumes to the same
bytes as a clean run, and chunk jobs merged afterwards give the same mesh as one mpirun."""

import glob
import json
import os
import subprocess

import pytest
from conftest import REPO, mpi_env, run_mpirecon

GRID, DEPTH = "2x2", "7"
RUN = ["--grid", GRID, "--depth", DEPTH, "--threads", "1", "-q"]


@pytest.fixture(scope="module")
def clean(montpellier_store, tmp_path_factory):
    """One uninterrupted run without a work directory: the reference bytes. Runs with a work
    directory solve chunk by chunk (--solver auto is open3d there), so this one does too."""
    mesh = str(tmp_path_factory.mktemp("clean") / "clean.ply")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--solver", "open3d",
                         *RUN], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(mesh, "rb") as fh:
        return fh.read()


def faulty(spec):
    return {"MPIRECON_INJECT_FAULT": spec}


def run_with_env(args, n, extra_env, timeout=300):
    cmd = ["mpirun", "-n", str(n), "--bind-to", "none"]
    for key in extra_env:
        cmd += ["-x", key]
    cmd += [os.path.join(REPO, ".venv", "bin", "python"), "-m", "mpirecon", *args]
    return subprocess.run(cmd, env=dict(mpi_env(), **extra_env), capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
def test_a_failed_chunk_is_reported_and_resume_completes_the_same_mesh(
        clean, montpellier_store, tmp_path):
    work, partial, final = str(tmp_path / "W"), str(tmp_path / "p.ply"), str(tmp_path / "f.ply")
    report = str(tmp_path / "r.json")
    proc = run_with_env(["reconstruct", montpellier_store, "-o", partial, "--workdir", work,
                         "--report", report, *RUN], 2, faulty("raise:2"))
    assert proc.returncode == 3, proc.stderr[-3000:]
    assert "chunks 2;" in proc.stderr and "--resume" in proc.stderr
    chunks = {c["id"]: c for c in json.load(open(report))["chunks"]}
    assert chunks[2]["status"] == "failed" and "fault injected" in chunks[2]["message"]
    solver = json.load(open(report))["resolved"]["solver"]
    assert solver["asked"] == "auto" and solver["used"] == "open3d"
    assert "--workdir" in solver["why"]
    assert b"mpirecon INCOMPLETE: chunks 2 failed" in open(partial, "rb").read(2000)
    log = open(os.path.join(work, "logs", "chunk_000002.log")).read()
    assert "Traceback" in log and "InjectedFault" in log  # the chunk's own log has it all
    assert json.load(open(os.path.join(work, "chunks", "chunk_000002.json")))["status"] == \
        "failed"
    kept = {p: os.path.getmtime(p) for p in glob.glob(os.path.join(work, "chunks", "*.npz"))}
    assert len(kept) == 3
    assert not os.path.exists(os.path.join(work, "merge"))

    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", final, "--workdir", work,
                         "--resume", *RUN], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert open(final, "rb").read() == clean  # byte-identical to the uninterrupted run
    assert all(os.path.getmtime(p) == t for p, t in kept.items())  # done chunks not redone
    # the finished meshes waited in W/merge (held.py) and went once written
    assert not os.path.exists(os.path.join(work, "merge"))


@pytest.mark.slow
def test_a_killed_rank_leaves_no_mesh_and_resume_completes_the_same_mesh(
        clean, montpellier_store, tmp_path):
    work, mesh = str(tmp_path / "W"), str(tmp_path / "m.ply")
    proc = run_with_env(["reconstruct", montpellier_store, "-o", mesh, "--workdir", work, *RUN],
                        2, faulty("exit:3"), timeout=120)
    assert proc.returncode != 0
    assert not os.path.exists(mesh) and not glob.glob(str(tmp_path / "*.ply*"))
    assert not glob.glob(os.path.join(work, "chunks", "*.tmp-*"))  # no half-written chunk
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--workdir", work,
                         "--resume", *RUN], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert open(mesh, "rb").read() == clean


def job(script, env):
    return subprocess.run(["bash", os.path.join(REPO, "jobs", script)],
                          env=dict(mpi_env(), **env), capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("scheduler", ["lsf", "slurm"])
def test_job_array_then_merge_equals_one_mpirun(scheduler, clean, montpellier_store, tmp_path):
    work, mesh = str(tmp_path / "W"), str(tmp_path / "array.ply")
    common = {"STORE": montpellier_store, "WORKDIR": work, "GRID": GRID, "MESH": mesh,
              "EXTRA_FLAGS": f"--depth {DEPTH} -q", "MPIRECON_HOME": REPO}
    if scheduler == "lsf":  # one chunk per element, as #BSUB -J "recon[1-4]" would run them
        tasks = [("lsf/chunks.lsf", {"LSB_JOBINDEX": str(i), "LSB_JOBID": "7"})
                 for i in range(1, 5)]
        merge = ("lsf/merge.lsf", {"LSB_DJOB_NUMPROC": "2", "LSB_JOBID": "8"})
    else:  # two chunks per task
        tasks = [("slurm/chunks.sbatch", {"SLURM_ARRAY_TASK_ID": str(i), "CHUNKS_PER_TASK": "2",
                                          "SLURM_CPUS_PER_TASK": "1"}) for i in (1, 2)]
        merge = ("slurm/merge.sbatch", {"SLURM_NTASKS": "2"})
    for script, env in tasks:
        proc = job(script, dict(common, **env))
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(glob.glob(os.path.join(work, "chunks", "*.npz"))) == 4
    proc = job(merge[0], dict(common, **merge[1]))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert open(mesh, "rb").read() == clean
    report = json.load(open(mesh.replace(".ply", "-report.json")))
    assert report["totals"]["chunks_done"] == 4 and report["ranks_used"] == 2


def test_array_job_directives():
    from test_jobs import directives

    lsf = directives(os.path.join(REPO, "jobs", "lsf", "chunks.lsf"), "#BSUB")
    assert lsf["-J"] == "recon[1-36]" and "%I" in lsf["-o"] and "%I" in lsf["-e"]
    lsf_merge = directives(os.path.join(REPO, "jobs", "lsf", "merge.lsf"), "#BSUB")
    assert lsf_merge["-w"] == "done(recon)"
    slurm = directives(os.path.join(REPO, "jobs", "slurm", "chunks.sbatch"), "#SBATCH")
    assert "--array=1-36" in slurm and any("%a" in k for k in slurm)
    submit = open(os.path.join(REPO, "jobs", "slurm", "submit_array.sh")).read()
    assert "--dependency=" in submit and "afterok" in submit


@pytest.mark.slow
def test_merge_of_missing_chunks_is_marked_incomplete(montpellier_store, tmp_path):
    work, mesh = str(tmp_path / "W"), str(tmp_path / "m.ply")
    proc = run_mpirecon(["reconstruct", montpellier_store, "--chunks", "0,3", "--workdir", work,
                         *RUN])
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = run_mpirecon(["merge", work, "-o", mesh])
    assert proc.returncode == 3
    assert "chunks 1 2;" in proc.stderr and "--chunks 1,2" in proc.stderr
    assert b"mpirecon INCOMPLETE: chunks 1 2 failed" in open(mesh, "rb").read(2000)
    # another configuration into the same directory is refused, naming both hashes
    proc = run_mpirecon(["reconstruct", montpellier_store, "--chunks", "1", "--workdir", work,
                         "--grid", GRID, "--depth", "8", "-q"])
    assert proc.returncode == 2 and "holds chunks of another run" in proc.stderr


def test_workdir_flags_are_checked(montpellier_store, tmp_path):
    cases = [
        (["--chunks", "1"], "--chunks needs --workdir"),
        (["--resume", "-o", str(tmp_path / "m.ply")], "--resume needs --workdir"),
        (["--chunks", "1", "--workdir", str(tmp_path / "W"), "-o", str(tmp_path / "m.ply")],
         "--chunks writes only into --workdir"),
        (["--chunks", "1,9", "--workdir", str(tmp_path / "W")], "--chunks 9"),
        ([], "an output mesh (-o) is needed"),
    ]
    for flags, message in cases:
        proc = run_mpirecon(["reconstruct", montpellier_store, "--grid", GRID, *flags])
        assert proc.returncode == 2 and message in proc.stderr, (flags, proc.stderr[-2000:])
    proc = run_mpirecon(["merge", str(tmp_path / "nowhere"), "-o", str(tmp_path / "m.ply")])
    assert proc.returncode == 2 and "not a work directory" in proc.stderr


@pytest.mark.slow
def test_chunk_timeout_stops_a_hung_chunk_and_a_crash_is_isolated(
        clean, montpellier_store, tmp_path):
    """Under --chunk-timeout a chunk's surface runs in a child process: a hang is stopped at
    the limit, a crash (the child dies) fails that chunk only, and the rest is the same."""
    work = str(tmp_path / "W")
    for spec, message in (("hang:2", "took longer than --chunk-timeout 10 s"),
                          ("exit:1", "its process died (exit status 137")):
        mesh = str(tmp_path / f"{spec[:4]}.ply")
        proc = run_with_env(["reconstruct", montpellier_store, "-o", mesh, "--workdir", work,
                             "--chunk-timeout", "10", *RUN], 2, faulty(spec), timeout=120)
        assert proc.returncode == 3, proc.stderr[-3000:]
        assert message in proc.stderr
        assert os.path.exists(mesh)  # the other chunks are written, marked incomplete
    mesh = str(tmp_path / "final.ply")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--workdir", work,
                         "--resume", "--chunk-timeout", "120", *RUN], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert open(mesh, "rb").read() == clean


@pytest.mark.slow
def test_a_damaged_kept_chunk_is_computed_again_on_resume(clean, montpellier_store, tmp_path):
    work, mesh = str(tmp_path / "W"), str(tmp_path / "m.ply")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--workdir", work, *RUN],
                        n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    kept = os.path.join(work, "chunks", "chunk_000001.npz")
    data = open(kept, "rb").read()
    with open(kept, "wb") as fh:  # as a disk error or a copy cut short would leave it
        fh.write(data[: len(data) // 2])
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", mesh, "--workdir", work,
                         "--resume", "--threads", "1", "--grid", GRID, "--depth", DEPTH], n=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "chunk 1:" in proc.stderr and "computing it again" in proc.stderr
    assert open(mesh, "rb").read() == clean


def test_a_fault_variable_left_set_is_announced_on_every_rank_and_a_bad_one_refused(
        montpellier_store, tmp_path):
    """The tests' fault injection ships in the package: a user's job that inherits
    MPIRECON_INJECT_FAULT from a test shell must never fail silently because of it."""
    mesh, report = str(tmp_path / "m.ply"), str(tmp_path / "r.json")
    small = ["--bbox", "770550,6277550,770600,6277600", "--depth", "6", "--threads", "1"]
    proc = run_with_env(["reconstruct", montpellier_store, "-o", mesh, "--report", report,
                         "-q", *small], 2, faulty("raise:999"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    for rank in (0, 1):
        assert (f"[{rank}/2] WARNING mpirecon.run.faults: rank {rank}: MPIRECON_INJECT_FAULT="
                "raise:999 is set: the test suite's fault injection is ACTIVE and will make "
                "chunk 999 raise an error") in proc.stderr, proc.stderr[-3000:]
    assert json.load(open(report))["resolved"]["fault_injection"] == "raise:999"
    os.remove(mesh)
    proc = run_with_env(["reconstruct", montpellier_store, "-o", mesh, *small], 2,
                        faulty("1"))
    assert proc.returncode == 2
    assert ("mpirecon: error: MPIRECON_INJECT_FAULT='1' is set in the environment: it is the "
            "test suite's fault injection") in proc.stderr
    assert proc.stderr.count("mpirecon: error") == 1 and not os.path.exists(mesh)
