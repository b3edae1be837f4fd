"""The example scripts run: the embedding example under mpirun -n 3, the parameter study in its
quick mode on the bunny (its table, JSON and trend lines)."""

import json
import os
import subprocess
import sys

import pytest
from conftest import REPO, mpi_env


@pytest.mark.slow
def test_embedding_example(montpellier_store, tmp_path):
    out = str(tmp_path / "embed.ply")
    proc = subprocess.run(["mpirun", "-n", "3", "--bind-to", "none", sys.executable,
                           os.path.join(REPO, "examples", "embed.py"), montpellier_store, out],
                          env=mpi_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "meshed" in proc.stdout and "computed" in proc.stdout
    assert os.path.getsize(out) > 100_000


@pytest.mark.slow
def test_parameter_study_quick_on_the_bunny(tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(REPO, "examples", "parameter_study.py"),
                           "--datasets", "bunny", "--quick", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.load(open(tmp_path / "parameter_study.json"))
    assert len(result["rows"]) == 15 and not [r for r in result["rows"] if "error" in r]
    assert {t["sweep"] for t in result["trends"]} >= {"poisson depth: triangles",
                                                       "bpa radius: holes"}
    assert "agrees" in proc.stdout or "DISAGREES" in proc.stdout
