"""benchmarks/reference_projection.py on the committed measurements: the padding rule it projects
with agrees with what the rehearsal's clients logged, the clients' rates reproduce the runs they
come from, every phase names its source, and nothing unmeasured is counted as nothing."""

import json
import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import reference_projection as projection  # noqa: E402

from mpirecon.poissonrecon.slabs import padded_over_own  # noqa: E402


@pytest.fixture(scope="module")
def rehearsal():
    with open(os.path.join(REPO, "benchmarks", "results", "rehearsal.json")) as fh:
        return json.load(fh)


def test_the_padding_rule_matches_what_the_rehearsals_clients_read(rehearsal):
    """A slab reads its own partitions and 4 more on each side that has a neighbour: at the
    rehearsal's two layouts (1,314 partitions spanned by 1,309 slabs; 42 by 4) that is within
    1% of the points its clients logged reading (own and padding)."""
    thin, wide = rehearsal["runs"]
    assert (thin["slabs"], thin["partition_depth"], wide["slabs"]) == (1309, 11, 4)
    assert thin["padded_over_own"] == pytest.approx(padded_over_own(1314, 1309), rel=0.01)
    assert wide["padded_over_own"] == pytest.approx(padded_over_own(42, 4), rel=0.01)


def test_the_client_rates_reproduce_the_runs_they_come_from(rehearsal):
    a, b = projection.client_rates(rehearsal)
    assert a > 0 and b > 0
    for run in rehearsal["runs"]:
        clients = sum(1 for n in run["slabs_per_rank"] if n)
        cells = run["surface_cells"] * run["padded_over_own"] / clients
        busy = run["seconds_solve"] - projection.server_serial(run)
        assert max(run["slabs_per_rank"]) * a + b * cells == pytest.approx(busy, rel=1e-9)
        assert 0 < projection.server_serial(run) < run["seconds_solve"]


def test_the_projection_names_every_source_and_counts_no_unmeasured_phase(tmp_path):
    out = tmp_path / "projection.json"
    projection.main(["--json", str(out)])
    saved = json.loads(out.read_text())
    assert set(saved["nodes"]) == {"15", "30"}
    for figures in saved["nodes"].values():
        counted = [p for p in figures["phases"] if "not counted" not in p["phase"]
                   and p["seconds"] is not None]
        assert all(p["from"] for p in figures["phases"])
        assert figures["seconds"] == pytest.approx(sum(p["seconds"] for p in counted), abs=1)
        unmeasured = [p for p in figures["phases"] if p["seconds"] is None]
        assert unmeasured and all("not counted" in p["from"] for p in unmeasured)
    assert saved["nodes"]["30"]["seconds"] < saved["nodes"]["15"]["seconds"]
    check = saved["check_on_the_50m_city"]
    assert check["error"] == pytest.approx(check["predicted_s"] / check["measured_s"] - 1,
                                           abs=1e-3)
