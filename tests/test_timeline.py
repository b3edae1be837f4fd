"""The run's timeline: stages timed on each rank, the distributed solver's phases read from
its client's log, and the per-stage sums that `mpirecon report` prints."""

import subprocess
import sys

import pytest

from mpirecon.poissonrecon.phases import (
    PHASES,
    WAIT,
    client_phases,
    client_slabs,
    client_step_peaks,
)
from mpirecon.parallel.timeline import Timeline, stage_seconds

# a PoissonReconClient's log (PoissonRecon 18.75, --verbose 2), shortened
CLIENT_LOG = """Got range: 76 (MB)
Range[0]: [ 0 , 15 ) +/- 4
#          Read input into tree: 0.3 (s)
[RECEIVE 1]   72   B: 0.5 (s)
[PROCESS 1]         : 2.5 (s), 564.0 (MB) / 563.8 (MB)
[SEND    1]   24   B: 0.0 (s)
#  Set interior FEM constraints: 4.1 (s)
[RECEIVE 3]    8   B: 0.0 (s)
[PROCESS 3]         : 9.7 (s), 566.3 (MB) / 566.2 (MB)
[SEND    3]    3 MiB: 0.0 (s)
[RECEIVE 5]    1 MiB: 2.8 (s)
[PROCESS 5]         : 5.7 (s), 554.1 (MB) / 566.2 (MB)
[RECEIVE 7]    3 MiB: 0.0 (s)
[PROCESS 7]         : 12.2 (s), 535.5 (MB) / 566.2 (MB)
[PROCESS 9]         : 1.0 (s), 535.5 (MB) / 566.2 (MB)
"""


def test_the_client_phases_lie_end_to_end_from_its_start():
    spans = client_phases(CLIENT_LOG, 10.0)
    assert [name for name, _, _ in spans] == [
        WAIT, "solver: points and normal field", "solver: system (FEM constraints)", WAIT,
        "solver: linear solve", "solver: surface extraction", "solver: step 9"]
    assert spans[0][1:] == (10.0, 10.5)
    assert spans[1][1:] == (10.5, 13.0)
    assert spans[-1][2] == pytest.approx(10.0 + 0.5 + 2.5 + 9.7 + 2.8 + 5.7 + 12.2 + 1.0)
    for (_, _, end), (_, start, _) in zip(spans, spans[1:]):
        assert start == pytest.approx(end)  # zero-second steps leave no span, no gap
    assert client_phases("", 3.0) == []


def test_a_stage_is_kept_when_it_raises_and_summed_per_rank():
    timeline = Timeline(started=0.0)
    timeline.now = iter([1.0, 2.5, 3.0, 4.0]).__next__
    with timeline.stage("read"):
        pass
    with pytest.raises(ValueError), timeline.stage("solve"):
        raise ValueError("the solve failed")
    timeline.add("solver: linear solve", 3.2, 3.7)
    rows = timeline.rows(rank=1)
    peaks = [row.pop("peak_rss_bytes", None) for row in rows]
    assert rows == [{"rank": 1, "stage": "read", "start": 1.0, "end": 2.5},
                    {"rank": 1, "stage": "solve", "start": 3.0, "end": 4.0},
                    {"rank": 1, "stage": "solver: linear solve", "start": 3.2, "end": 3.7}]
    # the rank's own stages carry its high-water mark; the solver's phases (added) none
    assert peaks[0] > 0 and peaks[1] >= peaks[0] and peaks[2] is None
    rows += [{"rank": 0, "stage": "read", "start": 0.5, "end": 3.5},
             {"rank": 0, "stage": "read", "start": 4.0, "end": 4.5}]
    sums = stage_seconds(rows)
    assert list(sums) == ["read", "solve", "solver: linear solve"]
    assert sums["read"] == pytest.approx((3.5, 5.0))  # rank 0's two spans; both ranks summed


def test_the_stage_that_raises_the_ranks_memory_shows_it():
    # a fresh process: this one's high-water mark may already stand above what is allocated
    code = """
import numpy as np
from mpirecon.parallel.timeline import Timeline
timeline = Timeline(started=0.0)
with timeline.stage("small"):
    pass
with timeline.stage("large"):
    held = np.ones(200_000_000 // 8)  # 200 MB, every page touched
print(*(row["peak_rss_bytes"] for row in timeline.rows(rank=0)))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    small, large = map(int, out.split())
    assert large - small >= 190e6


# two slabs of one client (--multi 2), as PoissonReconClient 18.75 logged them at 8 copies of
# the example block (benchmarks/solve_scale_benchmark.py weak), the lines between left out
MULTI_LOG = """Range[0]: [ 0 , 11 ) +/- 4
Input Points / Padded Input Points / Samples / Padded Samples: 188443 / 147172 / 163437 / 34998
Nodes [Padded Data Field 201754 / 13250277]: 2886585
Range[1]: [ 11 , 17 ) +/- 4
Input Points / Padded Input Points / Samples / Padded Samples: 215019 / 263064 / 177792 / 64765
[PROCESS 1]         : 2.2 (s), 518.7 (MB) / 518.7 (MB)
All Nodes / Active Nodes / Ghost Nodes: 3390841 / 3139336 / 251505
All Nodes / Active Nodes / Ghost Nodes: 3590889 / 3347864 / 243025
"""


def test_each_slabs_figures_come_from_the_client_log():
    first, second = client_slabs(MULTI_LOG)
    assert first == {"slab": 0, "partitions": [0, 11], "points": 188443,
                     "padding_points": 147172, "samples": 163437, "padding_samples": 34998,
                     "nodes": 3390841}
    assert second["slab"] == 1 and second["partitions"] == [11, 17]
    assert second["padding_points"] == 263064 and second["nodes"] == 3590889
    # a log cut short (a failed client) gives what it has
    assert client_slabs(MULTI_LOG.split("[PROCESS")[0])[1] == {
        "slab": 1, "partitions": [11, 17], "points": 215019, "padding_points": 263064,
        "samples": 177792, "padding_samples": 64765}
    assert client_slabs("") == []


def test_the_clients_own_peak_in_each_step_comes_from_its_log():
    # the first figure of each [PROCESS k] line (its sampled resident set), never the second
    # (ru_maxrss, which the client inherits from the rank that started it)
    peaks = client_step_peaks(CLIENT_LOG + "[PROCESS 3]         : 1.0 (s), 600.5 (MB) / 601 (MB)\n")
    assert peaks == {PHASES[1]: round(564.0 * 2**20), PHASES[3]: round(600.5 * 2**20),
                     PHASES[5]: round(554.1 * 2**20), PHASES[7]: round(535.5 * 2**20),
                     "solver: step 9": round(535.5 * 2**20)}
    assert client_step_peaks("") == {}
