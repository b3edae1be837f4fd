"""The solver's load balance alone: mpirecon's exact search (scripts/poissonrecon/
MpireconBalance.inl, solver patch level 4) against upstream's (PoissonRecon 18.75's
_DynamicProgrammingPartition, as patch level 3 left it), on the same counts, at the partitions
and slabs of the scale rehearsal (issue 37): 2^10 x 512, 2^11 x 1,309 (the reference job) and
2^12 x 4,000, on smooth, gapped and city-like counts of 1.18 billion points
(tests/synthetic.partition_counts).

    python benchmarks/balance_search_benchmark.py [--cases 10:512,11:1309,12:4000]
        [--kinds smooth,gapped,city] [--upstream-timeout 600] [--upstream-memory-gb 12]
        [--json benchmarks/results/balance_search.json]

Each search runs in PoissonReconBalance (the server's own Partition::optimize, on counts from a
file), one after the other. The table gives, per case, each search's seconds and the peak
memory it added to its process (its resident set's high-water mark after the search, less
before), the bytes the exact search says it held at most (with the cost model's bound,
planning/costmodel.load_balance_peak), and whether the two returned the same cuts. Upstream's
runs under a time limit and an address-space limit; where it does not finish, the table says
which limit stopped it. About 25 minutes with every case (upstream's at 2^12 takes most).
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time

from benchlib import REPO, print_table, write_json

sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "tests"))

from synthetic import partition_counts  # noqa: E402

from mpirecon.planning.costmodel import load_balance_peak  # noqa: E402
from mpirecon.poissonrecon.balance import BalanceFailed, load_balance  # noqa: E402

MB = 1e6
POINTS = 1.18e9


def measure(depth: int, slabs: int, kind: str, upstream_timeout: float,
            upstream_memory: int) -> dict:
    counts = partition_counts(kind, 2 ** depth, points=POINTS)
    exact = load_balance(counts, slabs, "exact", timeout=600)
    row = {"partition_depth": depth, "partitions": 2 ** depth, "slabs": slabs, "kind": kind,
           "points": int(counts.sum()), "largest_slab_points": exact.said["largest_slab_points"],
           "states": exact.said["states"], "exact_s": exact.seconds,
           "exact_added_peak_bytes": exact.transient, "exact_held_bytes": exact.said["peak_bytes"],
           "model_bound_bytes": load_balance_peak(2 ** depth, slabs,
                                                  exact.said["largest_slab_points"])}
    start = time.perf_counter()
    try:
        upstream = load_balance(counts, slabs, "upstream", timeout=upstream_timeout,
                                memory_bytes=upstream_memory)
    except BalanceFailed as exc:
        stopped = "time" if "over" in str(exc) else "memory"
        row.update(upstream_s=None, upstream_added_peak_bytes=None, same_cuts=None,
                   upstream_stopped=f"{stopped} ({time.perf_counter() - start:.0f} s)")
        return row
    row.update(upstream_s=upstream.seconds, upstream_added_peak_bytes=upstream.transient,
               same_cuts=upstream.cuts == exact.cuts, upstream_stopped=None)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", default="10:512,11:1309,12:4000",
                        help="partition depth:slabs, comma-separated")
    parser.add_argument("--kinds", default="smooth,gapped,city")
    parser.add_argument("--upstream-timeout", type=float, default=600.0)
    parser.add_argument("--upstream-memory-gb", type=float, default=12.0)
    parser.add_argument("--json", default=os.path.join(REPO, "benchmarks", "results",
                                                       "balance_search.json"))
    args = parser.parse_args()
    rows = []
    for case in args.cases.split(","):
        depth, slabs = (int(v) for v in case.split(":"))
        for kind in args.kinds.split(","):
            rows.append(measure(depth, slabs, kind, args.upstream_timeout,
                                int(args.upstream_memory_gb * 1e9)))
            r = rows[-1]
            print(f"2^{depth} x {slabs} {kind}: exact {r['exact_s']:.3f} s, upstream "
                  f"{r['upstream_s'] if r['upstream_s'] is not None else r['upstream_stopped']}",
                  flush=True)

    def mb(v):
        return "-" if v is None else f"{v / MB:.1f}"

    print_table(["case", "counts", "states", "exact s", "exact MB", "held MB", "bound MB",
                 "upstream s", "upstr. MB", "same cuts"],
                [[f"{r['partition_depth']}:{r['slabs']}", r["kind"], r["states"],
                  f"{r['exact_s']:.3f}", mb(r["exact_added_peak_bytes"]),
                  mb(r["exact_held_bytes"]), mb(r["model_bound_bytes"]),
                  f"{r['upstream_s']:.1f}" if r["upstream_s"] is not None
                  else r["upstream_stopped"].split()[0],
                  mb(r["upstream_added_peak_bytes"]),
                  "-" if r["same_cuts"] is None else ("yes" if r["same_cuts"] else "NO")]
                 for r in rows])
    write_json(args.json, {"date": datetime.date.today().isoformat(),
                           "machine": f"{os.cpu_count()} cores",
                           "upstream_timeout_s": args.upstream_timeout,
                           "upstream_memory_bytes": int(args.upstream_memory_gb * 1e9),
                           "rows": rows})


if __name__ == "__main__":
    main()
