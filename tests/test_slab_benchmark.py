"""The slab benchmark's slab boundaries from a server log (the readers and writers it shares
with --solver distributed are tested in test_distributed.py)."""

import os
import sys

import numpy as np
from conftest import REPO

sys.path.insert(0, os.path.join(REPO, "benchmarks"))
import slab_benchmark as sb  # noqa: E402


def test_slab_boundaries_from_the_server_log():
    # the server prints the unpadded ranges first, then the padded ones, in partitions of its
    # cube (2^PARTITION_DEPTH of them, the depth the benchmark runs the server with)
    p = 2 ** sb.PARTITION_DEPTH
    a, b = 3 * p // 8, 5 * p // 8
    log = ("Connected to process: 1 / 3\nConnected to process: 2 / 3\n"
           "Connected to process: 3 / 3\n"
           f"Range[ 0 ]: [ 0 , {a} )\nRange[ 1 ]: [ {a} , {b} )\nRange[ 2 ]: [ {b} , {p} )\n"
           f"Range[ 0 ]: [ 0 , {p // 2} )\nRange[ 1 ]: [ {p // 4} , {3 * p // 4} )\n"
           f"Range[ 2 ]: [ {p // 2} , {p} )\n")
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([150.0, 100.0, 20.0])
    side = 1.1 * 150.0
    got = sb.slab_boundaries(log, lo, hi)
    x0 = 75 - side / 2
    np.testing.assert_allclose(got, [x0 + 3 * side / 8, x0 + 5 * side / 8])
