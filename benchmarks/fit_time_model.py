"""The distributed solve's time model (mpirecon/planning/costmodel.py, CLIENT_SECONDS_*) against
every solve measured on this machine without oversubscription, and fitted again; and the
client's speed-up with threads. A tool of its own, like fit_cost_model.py.

    python benchmarks/fit_time_model.py [--json benchmarks/results/time_model_fit.json]

A client solves its slabs one after the other. Each slab costs a fixed part, a part per
surface cell and a part per point that it reads, its padding's included (slabs.padded_over_own:
a slab reads 4 partitions on each side that has a neighbour). The solve's time is its busiest
client's, plus the server's work while every client waits (its coarse solve and boundary
trees, where the run logged them: `server_phases`). The fit takes the least worst relative
error (fit_cost_model.minimax) over the runs of benchmarks/results: rehearsal.json (1,309 and 4
slabs of a 4.2 km strip), solve_scale_size.json (the 50 M city), solve_scale_example.json
(the example block, the latest measured run of each case: since 2026-12-25 solver patch
level 9's, while the rehearsal and the city solved at level 7 or before). Runs with more ranks
than this machine's 2 cores are left out (oversubscribed: their time is the machine's).
Threads: solve_scale_threads.json's one rank at 1 and at 2 threads, as Amdahl's serial fraction
(the one measurement this 2-core machine allows: more threads are an extrapolation). Takes a
second.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from benchlib import REPO, print_table, write_json
from fit_cost_model import minimax
from reference_projection import busy_clients, server_serial, spanned

sys.path.insert(0, REPO)

from mpirecon.poissonrecon.slabs import padded_over_own  # noqa: E402

RESULTS = os.path.join(REPO, "benchmarks", "results")
CORES = 2  # this machine's: runs with more ranks are oversubscribed


def _load(name: str) -> list[dict]:
    with open(os.path.join(RESULTS, name)) as fh:
        data = json.load(fh)
    return data["runs"] if isinstance(data, dict) else data


def padding(run: dict) -> float:
    """The points the clients read over the survey's: as logged, else the slabs' rule for a
    survey whose cube is a tenth wider than it (the plan's lattice margin)."""
    if "padded_over_own" in run:
        return run["padded_over_own"]
    return padded_over_own(spanned(run["partition_depth"]), run["slabs"])


def solves() -> list[dict]:
    """Every one-thread solve of the results on at most CORES ranks, the latest of each case."""
    runs = [dict(r, source="rehearsal", label=f"rehearsal-{r['slabs']}")
            for r in _load("rehearsal.json")]
    runs += [dict(min((r for r in _load("solve_scale_size.json") if r["slabs"] == 57),
                      key=lambda r: r["wall_s"]), source="50 M city", label="city-57")]
    latest: dict[str, dict] = {}
    for r in sorted(_load("solve_scale_example.json"), key=lambda r: r.get("measured", "")):
        latest[r["label"]] = dict(r, source="example")
    runs += list(latest.values())
    return [r for r in runs if r["ranks"] <= CORES]


def inputs(run: dict) -> list[float]:
    """The busiest client's slabs, padded surface cells and padded points (the survey's shared
    by the clients that have slabs)."""
    busy = busy_clients(run) if "slabs_per_rank" in run else min(run["ranks"], run["slabs"])
    ratio = padding(run) / busy
    return [max(run["slabs_per_rank"]) if "slabs_per_rank" in run else -(-run["slabs"] // busy),
            run["surface_cells"] * ratio, run["points"] * ratio]


def thread_speedup() -> dict:
    """One rank's solve at 1 and 2 threads (solve_scale_threads.json, the best of each) and
    Amdahl's serial fraction f of 1 / (f + (1 - f) / 2) = that speed-up."""
    rows = [r for r in _load("solve_scale_threads.json") if r["ranks"] == 1]
    one = min(r["seconds_solve"] for r in rows if r["threads"] == 1)
    two = min(r["seconds_solve"] for r in rows if r["threads"] == 2)
    speedup = one / two
    return {"one_thread_s": one, "two_threads_s": two, "speedup_2": round(speedup, 3),
            "serial_fraction": round(2 / speedup - 1, 3)}


def other_rates(city: dict) -> dict:
    """The server's serial rates (the rehearsal at 1,309 slabs: its coarse solve per covered
    x-y cell of the partition depth, its boundary trees per boundary) and the ranks' own stages
    per point of a rank (``city``: the 50 M city's fastest run, its wall less its solve)."""
    run = _load("rehearsal.json")[0]
    said = {p["name"]: p["seconds"] for p in run["server_phases"]}
    covered = run["surface_cells"] / 4 ** (run["lattice_depth"] - run["partition_depth"])
    return {"server_per_covered_cell_s": said["coarse solve"] / covered,
            "server_per_boundary_s": said["boundary trees"] / (run["slabs"] - 1),
            "rank_per_point_s": (city["wall_s"] - city["seconds_solve"]) * city["ranks"]
            / city["points"]}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=os.path.join(RESULTS, "time_model_fit.json"))
    args = parser.parse_args(argv)
    from mpirecon.planning import costmodel

    runs = solves()
    x = np.array([inputs(r) for r in runs])
    y = np.array([r["seconds_solve"] - server_serial(r) for r in runs])
    fitted, worst = minimax(x, y)
    committed = np.array([costmodel.CLIENT_SECONDS_PER_SLAB,
                          costmodel.CLIENT_SECONDS_PER_PADDED_CELL,
                          costmodel.CLIENT_SECONDS_PER_PADDED_POINT])
    rows = []
    for r, xi, yi in zip(runs, x, y):
        rows.append({"run": r.get("label", f"{r['source']}-{r['slabs']}"), "slabs": r["slabs"],
                     "busiest_slabs": int(xi[0]), "padded_cells": round(xi[1]),
                     "padded_points": round(xi[2]), "measured_s": round(float(yi), 1),
                     "committed_s": round(float(xi @ committed), 1),
                     "fitted_s": round(float(xi @ fitted), 1)})
    print_table(["run", "slabs", "busiest", "cells", "points", "measured", "committed",
                 "fitted"], [[r["run"], r["slabs"], r["busiest_slabs"],
                              f"{r['padded_cells']:.3g}", f"{r['padded_points']:.3g}",
                              r["measured_s"], r["committed_s"], r["fitted_s"]] for r in rows])
    errors = [r["committed_s"] / r["measured_s"] - 1 for r in rows]
    print(f"fitted: {fitted[0]:.4g} s per slab, {fitted[1] * 1e6:.4g} us per padded cell, "
          f"{fitted[2] * 1e6:.4g} us per padded point; worst error {worst:.1%}")
    print(f"committed: worst error {max(map(abs, errors)):.1%}")
    threads = thread_speedup()
    print(f"threads: {threads}")
    rates = other_rates(next(r for r in runs if r["source"] == "50 M city"))
    print(f"server and ranks: {rates}")
    write_json(args.json, {"rates": rates,
                           "fitted": {"per_slab_s": fitted[0], "per_padded_cell_s": fitted[1],
                                      "per_padded_point_s": fitted[2], "worst_error": worst},
                           "committed_worst_error": max(map(abs, errors)),
                           "threads": threads, "runs": rows})


if __name__ == "__main__":
    main()
