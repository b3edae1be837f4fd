"""The example and a benchmark run: the embedding example under mpirun -n 3, the parameter study
in its quick mode on the bunny (its table, JSON, and the verdicts of its trends)."""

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
    proc = subprocess.run([sys.executable, os.path.join(REPO, "benchmarks", "parameter_study.py"),
                           "--datasets", "bunny", "--quick", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.load(open(tmp_path / "parameter_study.json"))
    assert len(result["rows"]) == 15 and not [r for r in result["rows"] if "error" in r]
    assert all(r["triangles"] > 5_000 for r in result["rows"])  # every sweep made a bunny
    verdicts = {t["sweep"]: t for t in result["trends"]}
    # what docs/methods.md says of the bunny, from counts that do not depend on timing: its
    # 8,171 points saturate Poisson from depth 6 (the papers' 4x per level does not show),
    # pivoting's faces fall with clustering and with a stricter angle, and its holes grow
    assert not verdicts["poisson depth: triangles"]["agrees"]
    assert "saturated" in verdicts["poisson depth: triangles"]["measured"]
    for sweep in ("bpa clustering: triangles", "bpa angle_threshold: triangles",
                  "bpa angle_threshold: holes"):
        assert verdicts[sweep]["agrees"], verdicts[sweep]
    for sweep in verdicts:  # and the printed table says each one
        assert sweep in proc.stdout
