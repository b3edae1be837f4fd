"""The solver's load balance alone: PoissonReconBalance (scripts/poissonrecon/, built beside the
server by scripts/build_poissonrecon.sh) runs the patched server's own Partition::optimize on
point counts per partition, with mpirecon's exact search or upstream's, so that the tests and
benchmarks/balance_search_benchmark.py compare the two and measure them without a solve.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import tempfile
from dataclasses import dataclass

from ..errors import ConfigError
from .programs import find_programs, load_balance_said

BALANCE = "PoissonReconBalance"
SEARCH_ENV = "MPIRECON_LOAD_BALANCE"  # exact (mpirecon's, the default) or upstream
SEARCHES = ("exact", "upstream")


@dataclass
class Balance:
    """One search's answer: the cuts (where each slab but the first starts), its seconds, the
    program's peak resident set before and after it (bytes), and what the exact search said
    of itself (programs.load_balance_said; None for upstream's)."""

    cuts: list[int]
    seconds: float
    peak_before: int
    peak_after: int
    said: dict | None

    @property
    def transient(self) -> int:
        """The bytes the search added to the program's peak."""
        return max(self.peak_after - self.peak_before, 0)


class BalanceFailed(RuntimeError):
    """The program failed, ran out of its time, or of the memory it was given."""


def balance_program() -> str:
    path = os.path.join(os.path.dirname(find_programs()[0]), BALANCE)
    if not os.access(path, os.X_OK):
        raise ConfigError(f"{path} is missing: rebuild the solver with "
                          "'bash scripts/build_poissonrecon.sh'")
    return path


def load_balance(counts, slabs: int, search: str = "exact", timeout: float | None = None,
                 memory_bytes: int | None = None) -> Balance:
    """The cuts of the partitions' ``counts`` into ``slabs`` slabs by ``search``, in a process
    of its own (at most ``timeout`` seconds and an address space of ``memory_bytes``)."""
    if search not in SEARCHES:
        raise ValueError(f"search must be one of {SEARCHES}, not {search!r}")

    def limit():
        if memory_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))

    with tempfile.NamedTemporaryFile("w", suffix=".txt") as fh:
        fh.write(" ".join(str(int(c)) for c in counts))
        fh.flush()
        try:
            done = subprocess.run([balance_program(), fh.name, str(int(slabs))],
                                  capture_output=True, text=True, timeout=timeout,
                                  preexec_fn=limit, env={**os.environ, SEARCH_ENV: search})
        except subprocess.TimeoutExpired as exc:
            raise BalanceFailed(f"{search} search: over {timeout} s") from exc
    if done.returncode != 0:
        raise BalanceFailed(f"{search} search failed ({done.returncode}): "
                            f"{(done.stderr or done.stdout)[-1000:]}")
    answer = json.loads(done.stdout.strip().splitlines()[-1])
    return Balance(answer["cuts"], answer["seconds"], answer["maxrss_before_kb"] * 1024,
                   answer["maxrss_kb"] * 1024, load_balance_said(done.stdout))
