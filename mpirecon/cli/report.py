"""``mpirecon report``: a run's report summarised, and its timeline drawn."""

from __future__ import annotations

import json

from ..errors import InputError
from ..parallel.timeline import stage_seconds
from .summary import LISTED_RANKS, LISTED_ROWS, figures


def run(args) -> None:
    report_cli(args.report, args.plot, args.full)


def report_cli(path: str, plot: str | None, full: bool = False) -> None:
    """``mpirecon report``: the run's totals, its chunks' statuses and per-rank figures
    (summarised past LISTED_RANKS ranks unless ``full``); with ``plot`` its per-rank
    timeline."""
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
    failed = [c for c in report["chunks"] if c["status"] == "failed"]
    shown = failed if full else failed[:LISTED_ROWS]
    for c in shown:
        print(f"  chunk {c['id']} failed: {c['message']}")
    if len(shown) < len(failed):
        print(f"  ... and {len(failed) - len(shown)} more failed chunks (--full lists them)")
    _print_ranks(report.get("ranks", []), full)
    stages = stage_seconds(report.get("timeline") or [])
    if stages:
        print("  stage: most seconds on one rank / summed over ranks")
        for stage, (most, summed) in stages.items():
            print(f"    {stage}: {most:.2f} / {summed:.2f}")
    if plot:
        from ..output.pictures import plot_timeline

        plot_timeline(report, plot)
        print(f"wrote {plot}")


def _print_ranks(ranks: list[dict], full: bool) -> None:
    if full or len(ranks) <= LISTED_RANKS:
        for r in ranks:
            print(f"  rank {r['rank']}: chunks {r.get('chunks')}, busy {r.get('busy_seconds')} "
                  f"s, peak RSS {r['peak_rss_bytes'] / 1e6:.0f} MB")
        return
    names = [f"rank {r['rank']}" for r in ranks]
    print("  ranks' busy " + figures([r.get("busy_seconds") or 0.0 for r in ranks], names, "s",
                                    fmt="{:.1f}"))
    print("  ranks' peak RSS " + figures([r["peak_rss_bytes"] / 1e6 for r in ranks], names,
                                        "MB"))
    print("  (every rank: --full, or the report's ranks)")


def add_parser(sub, common) -> None:
    """The ``report`` subcommand and its flags."""
    rep = sub.add_parser("report", parents=[common],
                         help="summarise a run's report; --plot draws its per-rank timeline")
    rep.add_argument("report", help="report JSON written by reconstruct/merge --report")
    rep.add_argument("--plot", default=None, metavar="PNG",
                     help="per-rank timeline: every stage, the distributed solver's phases")
    rep.add_argument("--full", action="store_true",
                     help=f"every rank's line and every failed chunk (by default more than "
                          f"{LISTED_RANKS} ranks or {LISTED_ROWS} failed chunks are summarised)")
