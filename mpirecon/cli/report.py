"""``mpirecon report``: a run's report summarised, and its timeline drawn."""

from __future__ import annotations

import json

from ..errors import InputError
from ..run.timeline import stage_seconds


def run(args) -> None:
    report_cli(args.report, args.plot)


def report_cli(path: str, plot: str | None) -> None:
    """``mpirecon report``: the run's totals, its chunks' statuses and per-rank figures; with
    ``plot`` its per-rank timeline."""
    try:
        with open(path) as fh:
            report = json.load(fh)
        totals = report["totals"]
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: not a readable mpirecon report: {exc}") from None
    print(f"{report.get('output') or report.get('workdir')}: {totals['vertices']} vertices, "
          f"{totals['triangles']} triangles; {totals['chunks']} chunks ({totals['chunks_done']} "
          f"done, {totals['chunks_empty']} empty, {totals.get('chunks_failed', 0)} failed) on "
          f"{report.get('ranks_used')} ranks in {totals['seconds']} s")
    for c in report["chunks"]:
        if c["status"] == "failed":
            print(f"  chunk {c['id']} failed: {c['message']}")
    for r in report.get("ranks", []):
        print(f"  rank {r['rank']}: chunks {r.get('chunks')}, busy {r.get('busy_seconds')} s, "
              f"peak RSS {r['peak_rss_bytes'] / 1e6:.0f} MB")
    stages = stage_seconds(report.get("timeline") or [])
    if stages:
        print("  stage: most seconds on one rank / summed over ranks")
        for stage, (most, summed) in stages.items():
            print(f"    {stage}: {most:.2f} / {summed:.2f}")
    if plot:
        from ..output.pictures import plot_timeline

        plot_timeline(report, plot)
        print(f"wrote {plot}")


def add_parser(sub, common) -> None:
    """The ``report`` subcommand and its flags."""
    rep = sub.add_parser("report", parents=[common],
                         help="summarise a run's report; --plot draws its per-rank timeline")
    rep.add_argument("report", help="report JSON written by reconstruct/merge --report")
    rep.add_argument("--plot", default=None, metavar="PNG",
                     help="per-rank timeline: every stage, the distributed solver's phases")
