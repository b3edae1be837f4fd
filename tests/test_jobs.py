"""The LSF and Slurm job scripts: their directives, and their command run locally under
mpirun -n 2 with the variables the scheduler would set."""

import json
import os
import re
import shlex
import subprocess

import pytest
from conftest import REPO, mpi_env

LSF = os.path.join(REPO, "jobs", "lsf", "reconstruct.lsf")
SLURM = os.path.join(REPO, "jobs", "slurm", "reconstruct.sbatch")


def directives(path, prefix):
    out = {}
    for line in open(path):
        if line.startswith(prefix):
            words = shlex.split(line[len(prefix):])
            out[words[0]] = words[1] if len(words) > 1 else True
    return out


def test_lsf_directives():
    d = directives(LSF, "#BSUB")
    assert int(d["-n"]) >= 1
    ptile = int(re.fullmatch(r"span\[ptile=(\d+)\]", d["-R"]).group(1))
    assert int(d["-n"]) % ptile == 0
    assert re.fullmatch(r"\d+:\d\d", d["-W"])
    assert "%J" in d["-o"] and "%J" in d["-e"] and d["-o"] != d["-e"]


def test_slurm_directives():
    d = {k.split("=")[0]: k.split("=")[1] for k in directives(SLURM, "#SBATCH")}
    assert int(d["--ntasks"]) % int(d["--ntasks-per-node"]) == 0
    assert int(d["--cpus-per-task"]) >= 1
    assert re.fullmatch(r"\d+:\d\d:\d\d", d["--time"])
    assert "%j" in d["--output"] and "%j" in d["--error"]


@pytest.mark.slow
@pytest.mark.parametrize("script,scheduler_env", [
    (LSF, {"LSB_DJOB_NUMPROC": "2", "LSB_JOBID": "101", "LS_SUBCWD": REPO}),
    (SLURM, {"SLURM_NTASKS": "2", "SLURM_CPUS_PER_TASK": "1", "SLURM_JOB_ID": "202",
             "SLURM_SUBMIT_DIR": REPO}),
])
def test_job_script_runs_locally(script, scheduler_env, montpellier_store, tmp_path):
    mesh = str(tmp_path / "mesh.ply")
    env = dict(mpi_env(), **scheduler_env, STORE=montpellier_store, MESH=mesh, GRID="2x2",
               EXTRA_FLAGS="--depth 7 -q")
    proc = subprocess.run(["bash", script], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.load(open(str(tmp_path / "mesh-report.json")))
    assert report["ranks_used"] == 2 and report["totals"]["chunks_done"] == 4
    assert os.path.getsize(mesh) > 100_000


def test_job_script_refuses_to_run_outside_its_scheduler(tmp_path):
    env = {k: v for k, v in mpi_env().items() if not k.startswith(("LSB_", "SLURM_"))}
    for script in (LSF, SLURM):
        proc = subprocess.run(["bash", script], env=env, capture_output=True, text=True,
                              timeout=30)
        assert proc.returncode != 0 and ("LSB_DJOB_NUMPROC" in proc.stderr
                                         or "SLURM_NTASKS" in proc.stderr)
