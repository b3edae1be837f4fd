"""The reference job (1.18 billion points) projected phase by phase from measured rates (issue 37),
on 15 and on 30 nodes of 16 ranks, one thread each: every figure names the measurement it comes
from, and a phase with no measurement says so instead of counting as nothing.

    python benchmarks/reference_projection.py [--json PATH]

Reads benchmarks/results/: rehearsal.json (the solve at the reference layout, 2^11 partitions
and 1,309 slabs, and the same survey with 4 slabs), balance_search.json (the load balance on
city-like counts of 1.18e9 points at 2^11 x 1,309), solve_scale_size.json (the 50 M city: its
surface cells per point and the ranks' seconds outside the solve) and cost_model_fit.json
(the plan's layout for the reference job and its processes' models). Takes a second.

The clients' time: a client solves its slabs one after the other, each in ``a + b x padded
cells`` seconds (one thread), a and b fitted exactly to the rehearsal's two runs: a slab
reads its own partitions and 4 on each side that has a neighbour (slabs.padded_over_own:
8.98 for the rehearsal's 1,309 slabs, whose clients logged 8.96, and 1.59 for its 4 slabs, as
logged). The fit is checked on the 50 M city, a denser survey, and its error printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from benchlib import REPO, print_table, write_json

sys.path.insert(0, REPO)

from mpirecon.poissonrecon.slabs import padded_over_own  # noqa: E402

RESULTS = os.path.join(REPO, "benchmarks", "results")
RANKS_PER_NODE = 16
POINTS = 1.18e9


def spanned(depth: int) -> float:
    """The partitions a survey spans at ``depth`` when its cube is a tenth wider than it (the
    plan's lattice margin; the 50 M city's extent in partitions is not kept)."""
    return 2 ** depth / 1.1


def busy_clients(run: dict) -> int:
    return sum(1 for n in run["slabs_per_rank"] if n)


def _load(name: str):
    with open(os.path.join(RESULTS, name)) as fh:
        return json.load(fh)


def server_serial(run: dict) -> float:
    """The seconds the server works while every client waits: its steps' own work and sends
    (not its waits for the clients, nor the stages that contain the steps); 0 for a run whose
    server was not logged phase by phase."""
    return sum(p["seconds"] for p in run.get("server_phases", ())
               if "wait" not in p["name"] and "client_peak_bytes" not in p)


def client_rates(rehearsal: dict) -> tuple[float, float]:
    """(a: seconds per slab, b: seconds per padded surface cell) of one client thread, solved
    from the rehearsal's two runs: each run's busiest client took (its solve less the server's
    serial work) for its slabs and their padded cells."""
    rows = []
    for run in rehearsal["runs"]:
        busy = run["seconds_solve"] - server_serial(run)
        rows.append((max(run["slabs_per_rank"]),
                     run["surface_cells"] * run["padded_over_own"] / busy_clients(run), busy))
    (s1, c1, t1), (s2, c2, t2) = rows
    b = (t1 * s2 - t2 * s1) / (c1 * s2 - c2 * s1)
    return (t1 - b * c1) / s1, b


def city_check(a: float, b: float, city: dict) -> dict:
    """The client rates against the 50 M city's solve (its slabs' padding from its layout)."""
    cells = (city["surface_cells"] * padded_over_own(spanned(city["partition_depth"]),
                                                     city["slabs"]) / busy_clients(city))
    predicted = max(city["slabs_per_rank"]) * a + b * cells
    return {"measured_s": city["seconds_solve"], "predicted_s": round(predicted, 1),
            "error": round(predicted / city["seconds_solve"] - 1, 3)}


def phases(nodes: int, a: float, b: float, inputs: dict) -> list[tuple[str, float, str, bool]]:
    """(phase, seconds, where the rate comes from, counted in the total) of the reference job
    on ``nodes``; the clients' twice: at the rehearsal's rates (not counted), and scaled by
    their error on the 50 M city (a denser survey), which counts instead. An unmeasured phase
    has NaN seconds and is not counted."""
    layout, rehearsal_run, city = inputs["layout"], inputs["rehearsal_run"], inputs["city"]
    ranks = nodes * RANKS_PER_NODE
    slabs, depth = layout["slabs"], layout["partition_depth"]
    cells = layout["surface_cells"]
    clients = min(ranks, slabs)
    per_client = math.ceil(slabs / clients)
    ratio = padded_over_own(spanned(depth), slabs)
    slab_seconds = a + b * cells * ratio / slabs
    # the ranks' own stages per point (read, normals, points file, cut, trim, write), from the
    # 50 M city's fastest run: its wall less its solve, over its points per rank
    own_rate = (city["wall_s"] - city["seconds_solve"]) * city["ranks"] / city["points"]
    said = {p["name"]: p["seconds"] for p in rehearsal_run["server_phases"]}
    boundaries = rehearsal_run["slabs"] - 1
    # the server's coarse solve grows with the x-y cells it covers at depth p: the reference's
    # surface cells over 4^(its depth - p), against the rehearsal's over 4^(13 - 11)
    coarse_scale = (cells / 4 ** (layout["lattice_depth"] - depth)) / (
        rehearsal_run["surface_cells"] / 4 ** (rehearsal_run["lattice_depth"] - depth))
    rows = [
        ("ranks: read, normals, points file, cut, trim, write", own_rate * POINTS / ranks,
         "50 M city, wall less solve, per point per rank"),
        ("server: load balance", inputs["balance_s"],
         "balance_search.json, city-like counts at 2^11 x 1,309"),
        ("clients at the rehearsal's rates (not counted)", per_client * slab_seconds,
         f"{per_client} slabs of {slab_seconds:.0f} s (a + b x padded cells, padding "
         f"x{ratio:.2f})"),
        ("clients, scaled by the 50 M city's check", per_client * slab_seconds
         / (1 + inputs["city_error"]), f"the line above / (1 {inputs['city_error']:+.3f})"),
        ("server: coarse solve", said["coarse solve"] * coarse_scale,
         f"rehearsal's {said['coarse solve']} s x {coarse_scale:.1f} (covered cells at 2^p)"),
        ("server: boundary trees", said["boundary trees"] / boundaries * (slabs - 1),
         f"rehearsal's {1000 * said['boundary trees'] / boundaries:.0f} ms per boundary; "
         "longer cuts not measured"),
        ("server: sends", sum(s for n, s in said.items() if n.endswith(": send"))
         / rehearsal_run["slabs"] * slabs, "rehearsal's per slab, on one machine's sockets"),
        ("server: merge (the clients write the slab files)", said["merge"],
         "rehearsal's, at 1,309 slabs"),
        ("3D Tiles", math.nan, "not measured at scale: not counted")]
    return [(p, s, f, "not counted" not in p and not math.isnan(s)) for p, s, f in rows]


def memory_per_node(layout: dict) -> dict:
    """A node of RANKS_PER_NODE ranks and their clients (the plan's models; the client's
    also with its padding counted as its own points, which the model does not do), and
    rank 0's node with the server."""
    from mpirecon.planning import costmodel

    ratio = padded_over_own(spanned(layout["partition_depth"]), layout["slabs"])
    share = costmodel.SLAB_IMBALANCE / layout["slabs"]
    client = costmodel.solve_client_peak(layout["surface_cells"], POINTS, layout["slabs"])
    padded = (costmodel.CLIENT_BASE + (costmodel.CLIENT_PER_POINT * POINTS
                                       + costmodel.CLIENT_PER_SURFACE_CELL
                                       * layout["surface_cells"]) * share * ratio)
    out = {"client_model_mb": round(client / 1e6), "client_padded_mb": round(padded / 1e6),
           "server_mb": layout["server_mb"]}
    for nodes in (15, 30):
        ranks = nodes * RANKS_PER_NODE
        points, cells = POINTS / ranks, layout["surface_cells"] / ranks
        for chunks in (1, 4):  # a rank's chunks, in one column: its largest is 1/chunks
            own = costmodel.distributed_own_peak(points, points / chunks, cells, cells / chunks)
            key = f"{nodes}_nodes_{chunks}_chunks_per_rank"
            out[key] = {"rank_own_mb": round(own / 1e6),
                        "node_gb": round(RANKS_PER_NODE * (own + client) / 1e9, 1),
                        "node_gb_padded_clients": round(RANKS_PER_NODE * (own + padded) / 1e9,
                                                        1)}
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=os.path.join(RESULTS, "reference_projection.json"))
    args = parser.parse_args(argv)
    rehearsal = _load("rehearsal.json")
    city = min((r for r in _load("solve_scale_size.json")["runs"] if r["slabs"] == 57),
               key=lambda r: r["wall_s"])
    balance = [r for r in _load("balance_search.json")["rows"] if r["partitions"] == 2048
               and r["slabs"] == 1309 and r["kind"] == "city"][0]
    layout = dict(_load("cost_model_fit.json")["projection"][0])
    a, b = client_rates(rehearsal)
    check = city_check(a, b, city)
    inputs = {"layout": layout, "rehearsal_run": rehearsal["runs"][0], "city": city,
              "balance_s": balance["exact_s"], "city_error": check["error"]}
    out = {"client_seconds_per_slab": a, "client_seconds_per_padded_cell": b,
           "check_on_the_50m_city": check, "memory": memory_per_node(layout),
           "layout": layout, "nodes": {}}
    print(f"one client thread: {a:.3f} s per slab + {b * 1e6:.2f} us per padded surface cell; "
          f"on the 50 M city's solve: {out['check_on_the_50m_city']}")
    for nodes in (15, 30):
        rows = phases(nodes, a, b, inputs)
        total = sum(s for _, s, _, counted in rows if counted)
        out["nodes"][nodes] = {"phases": [{"phase": p, "from": f,
                                           "seconds": None if math.isnan(s) else round(s, 1)}
                                          for p, s, f, _ in rows], "seconds": round(total)}
        print(f"\n{nodes} nodes, {nodes * RANKS_PER_NODE} ranks, {layout['slabs']} slabs over "
              f"2^{layout['partition_depth']}: {total:.0f} s")
        print_table(["phase", "seconds", "from"],
                    [[p, "-" if math.isnan(s) else round(s, 1), f] for p, s, f, _ in rows])
    print("\nmemory (16 ranks a node, each with its client; the server beside rank 0):")
    print(json.dumps(out["memory"], indent=1))
    write_json(args.json, out)


if __name__ == "__main__":
    main()
