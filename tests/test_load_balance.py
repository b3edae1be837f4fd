"""The solver's load balance (scripts/poissonrecon/MpireconBalance.inl, patch level 4): the
server cuts its 2^p partitions into slabs by mpirecon's exact search, which must return
upstream's cuts for the same counts (upstream's search stays in the build for this), and the
cuts exhaustive enumeration finds where that is possible; at the reference job's scale it
must fit the server's memory on counts alone. PoissonReconBalance runs the server's own
optimize() on counts (mpirecon/poissonrecon/balance.py)."""

import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from synthetic import partition_counts

from mpirecon.planning.costmodel import SERVER_BASE, SERVER_MEMORY, load_balance_peak
from mpirecon.poissonrecon.balance import SEARCH_ENV, BalanceFailed, balance_program, load_balance

REFERENCE = (2 ** 11, 1309)  # the reference job's partitions and slabs (issue 37)


def enumerated(counts, slabs):
    """Every cut, in order: the first whose slabs' counts, sorted largest first, are least
    (upstream's rule: its energies are the squares, which order as the counts do)."""
    sums = np.concatenate([[0], np.cumsum(counts)])
    best = None
    for cuts in itertools.combinations(range(1, len(counts)), slabs - 1):
        ends = (0, *cuts, len(counts))
        sizes = sorted((sums[b] - sums[a] for a, b in zip(ends, ends[1:])), reverse=True)
        if best is None or sizes < best[0]:
            best = (sizes, list(cuts))
    return best[1]


def cases(seed, count, sizes):
    """``count`` (counts, slabs) of every kind, with partitions drawn from ``sizes``."""
    rng = np.random.default_rng(seed)
    kinds = ("random", "tied", "gapped", "city", "smooth")
    for i in range(count):
        n = int(rng.integers(*sizes))
        counts = partition_counts(kinds[i % len(kinds)], n, points=float(rng.choice([1e3, 1e9])),
                                  seed=int(rng.integers(1 << 30)))
        yield counts, int(rng.integers(1, n + 1))


def test_the_exact_search_cuts_as_upstreams_does():
    """300 cases of 16-300 partitions: random, tied (three values), gapped (30% covered),
    city-like and smooth counts, of a thousand points or a billion; any number of slabs."""
    differ = []
    for counts, slabs in cases(0, 300, (16, 301)):
        exact = load_balance(counts, slabs, "exact")
        upstream = load_balance(counts, slabs, "upstream")
        assert len(exact.cuts) == slabs - 1 and exact.said["slabs"] == slabs
        if exact.cuts != upstream.cuts:
            differ.append((list(counts), slabs, exact.cuts, upstream.cuts))
    assert not differ, differ[:3]


def test_the_exact_search_is_the_optimum_at_small_sizes():
    """Every number of slabs of 1-9 partitions, against every cut there is: both searches."""
    rng = np.random.default_rng(1)
    checked = 0
    for n in range(1, 10):
        for kind in ("random", "tied", "gapped", "city"):
            counts = partition_counts(kind, n, points=60.0, seed=int(rng.integers(1 << 30)))
            for slabs in range(1, n + 1):
                best = enumerated(counts, slabs)
                assert load_balance(counts, slabs, "exact").cuts == best, (counts, slabs)
                assert load_balance(counts, slabs, "upstream").cuts == best, (counts, slabs)
                checked += 1
    assert checked == 4 * 45


@pytest.mark.parametrize("kind", ["smooth", "gapped", "city"])
def test_the_server_fits_its_memory_at_the_reference_scale(kind):
    """1.18 billion points over 2^11 partitions into 1,309 slabs (upstream's search took
    minutes and about 2 GB here): the exact search holds no more than the cost model's bound,
    which with the server's base fits the memory the server is given."""
    partitions, slabs = REFERENCE
    counts = partition_counts(kind, partitions, points=1.18e9)
    found = load_balance(counts, slabs, "exact", timeout=120)
    said = found.said
    assert said["partitions"] == partitions and said["slabs"] == slabs
    sums = np.concatenate([[0], np.cumsum(counts)])
    ends = [0, *found.cuts, partitions]
    assert max(sums[b] - sums[a] for a, b in zip(ends, ends[1:])) == said["largest_slab_points"]
    bound = load_balance_peak(partitions, slabs, said["largest_slab_points"])
    assert said["peak_bytes"] <= bound and found.transient <= bound, (said, found.transient)
    assert SERVER_BASE + bound <= SERVER_MEMORY


def test_what_cannot_be_cut_fails_clearly(tmp_path):
    """More slabs than partitions, an unknown search or a file that is not counts is an
    error, never a wrong cut."""
    with pytest.raises(BalanceFailed, match="cannot cut 4 partitions into 5 slabs"):
        load_balance([1, 2, 3, 4], 5, "exact")
    with pytest.raises(ValueError, match="search must be one of"):
        load_balance([1, 2, 3, 4], 2, "fastest")
    # the patched optimize() itself, as the server runs it
    counts = tmp_path / "counts.txt"
    counts.write_text("1 2 3 4")
    done = subprocess.run([balance_program(), str(counts), "2"], capture_output=True,
                          text=True, env={**os.environ, SEARCH_ENV: "fastest"})
    assert done.returncode != 0 and "must be exact or upstream" in done.stderr
    counts.write_text("1 2 three")
    done = subprocess.run([balance_program(), str(counts), "2"], capture_output=True, text=True)
    assert done.returncode != 0 and "not a list of counts" in done.stderr


def test_the_benchmark_prints_its_table(tmp_path):
    """benchmarks/balance_search_benchmark.py on one small case: both searches, the same
    cuts, its table and its JSON."""
    from conftest import REPO

    out = tmp_path / "balance.json"
    done = subprocess.run([sys.executable, os.path.join(REPO, "benchmarks",
                                                           "balance_search_benchmark.py"),
                           "--cases", "7:40", "--kinds", "gapped,city", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "same cuts" in done.stdout
    rows = json.loads(out.read_text())["rows"]
    assert [r["kind"] for r in rows] == ["gapped", "city"]
    assert all(r["same_cuts"] is True and r["states"] > 0 for r in rows)
