"""The slab benchmark's slab boundaries from a server log (the readers and writers it shares
with --solver distributed are tested in test_distributed.py)."""

import os
import sys

import numpy as np
from conftest import REPO

sys.path.insert(0, os.path.join(REPO, "benchmarks"))
import slab_benchmark as sb  # noqa: E402


def test_slab_boundaries_from_the_server_log():
    # the server prints the unpadded ranges first, then the padded ones
    log = ("Connected to process: 1 / 3\nConnected to process: 2 / 3\n"
           "Connected to process: 3 / 3\n"
           "Range[ 0 ]: [ 0 , 12 )\nRange[ 1 ]: [ 12 , 20 )\nRange[ 2 ]: [ 20 , 32 )\n"
           "Range[ 0 ]: [ 0 , 16 )\nRange[ 1 ]: [ 8 , 24 )\nRange[ 2 ]: [ 16 , 32 )\n")
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([150.0, 100.0, 20.0])
    side = 1.1 * 150.0
    got = sb.slab_boundaries(log, lo, hi)
    x0 = 75 - side / 2
    np.testing.assert_allclose(got, [x0 + 12 * side / 32, x0 + 20 * side / 32])
