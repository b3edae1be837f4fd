"""The plan per node (planning/nodes.py) and the tiled survey it plans the reference job on
(store/tiled.py): every node within its memory, the fastest layout that fits, and the survey
tiled as asked."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import run_mpirecon

from mpirecon.config import PoissonConfig, ReconstructionConfig
from mpirecon.errors import ConfigError
from mpirecon.planning import costmodel
from mpirecon.planning.nodes import Nodes, node_peaks, plan_for_nodes, slab_memory_for_node
from mpirecon.store.format import read_cell_offsets, read_meta
from mpirecon.store.tiled import tiled_survey

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_a_tiled_survey_mirrors_the_store_to_the_points_asked(montpellier_store):
    meta = read_meta(montpellier_store)
    offsets = read_cell_offsets(meta)
    survey = tiled_survey(meta, offsets, 20.5 * meta.point_count, most_cells_across=1024)
    nx, ny = survey.copies
    assert 21 <= nx * ny < 21 + max(nx, ny)  # enough copies, not a row more
    assert survey.meta.point_count == nx * ny * meta.point_count  # merged cells keep counts
    assert survey.offsets[0] == 0 and survey.offsets[-1] == survey.meta.point_count
    assert np.all(np.diff(survey.offsets) >= 0)
    assert max(survey.meta.cell_shape) <= 1024 and survey.merge & (survey.merge - 1) == 0
    assert survey.meta.cell_size == meta.cell_size * survey.merge
    ncx, ncy = survey.meta.cell_shape
    b = survey.meta.bbox
    assert b[3] - b[0] == pytest.approx(ncx * survey.meta.cell_size)
    assert b[4] - b[1] == pytest.approx(ncy * survey.meta.cell_size)
    assert 0.4 < (b[3] - b[0]) / (b[4] - b[1]) < 2.5  # about square
    counts = np.diff(survey.offsets).reshape(ncy, ncx)
    wx, wy = ncx // nx, ncy // ny
    first = counts[:wy, :wx]
    assert np.array_equal(counts[:wy, wx:2 * wx], first[:, ::-1])  # mirrored along x
    assert np.array_equal(counts[wy:2 * wy, :wx], first[::-1, :])  # ... and along y
    # merged cells cover a little more ground than the store's (the example: 8% at 8 to 1)
    assert 1.0 <= survey.covered_ratio < 1.2
    with pytest.raises(ConfigError, match="at least the store's"):
        tiled_survey(meta, offsets, meta.point_count / 2)


def test_a_nodes_peak_is_the_larger_of_its_ranks_own_and_solving_sums():
    plan = SimpleNamespace(n_ranks=4, own_peaks=[5.0, 1.0, 2.0, 2.0],
                           solving_peaks=[4.0, 1.0, 3.0, 3.0])
    # ranks 0-1 on the first node, 2-3 on the second: the stages are not at once
    assert node_peaks(plan, 2) == [6.0, 6.0]
    assert node_peaks(plan, 4) == [11.0]
    assert node_peaks(plan, 1) == [5.0, 1.0, 3.0, 3.0]
    assert slab_memory_for_node(10e9, 4, 1e9) == pytest.approx(
        (10e9 - 4 * costmodel.RSS_BASE - 1e9) / 4)


def _config(resolution=0.2):
    return ReconstructionConfig(poisson=PoissonConfig(resolution=resolution,
                                                      solver="distributed")).validate()


def test_the_node_plan_fits_every_node_and_takes_the_fastest_layout(montpellier_store):
    meta = read_meta(montpellier_store)
    nodes = Nodes(2, 2.0e9, 2)
    chosen = plan_for_nodes(meta, _config(), nodes)
    plan = chosen.plan
    assert plan.n_ranks == nodes.count * chosen.ranks_per_node
    assert chosen.threads == nodes.cores // chosen.ranks_per_node
    assert len(plan.chunks) >= plan.n_ranks
    assert chosen.node_peaks == node_peaks(plan, chosen.ranks_per_node)
    assert len(chosen.node_peaks) == nodes.count and chosen.largest_node <= nodes.memory
    # the first node holds its ranks with their clients and the server while they solve
    solve = plan.solve
    first = sum(costmodel.RSS_BASE + (solve["client_peak_bytes"] if n else 0.0)
                for n in solve["slabs_per_rank"][:chosen.ranks_per_node])
    assert chosen.node_peaks[0] >= first + solve["server_peak_bytes"] - 1
    # one row per distinct number of ranks a node (2 cores: 2 ranks of 1 thread, 1 of 2)
    assert [(t["ranks_per_node"], t["threads"]) for t in chosen.tried] == [(2, 1), (1, 2)]
    fitting = [t for t in chosen.tried if t["fits"]]
    assert min(t["seconds"] for t in fitting) == round(chosen.seconds["total"])
    phases = chosen.seconds
    assert phases["total"] == pytest.approx(phases["ranks"] + phases["clients"]
                                            + phases["server"])
    # less memory a node: each client is given less, so its slabs are smaller
    tight = plan_for_nodes(meta, _config(), Nodes(2, 1.4e9, 2))
    assert tight.largest_node <= 1.4e9
    assert (tight.plan.solve["client_peak_bytes"] <= solve["client_peak_bytes"]
            or tight.ranks_per_node < chosen.ranks_per_node)
    with pytest.raises(ConfigError, match="no layout fits 0.50 GB per node on 2 nodes"):
        plan_for_nodes(meta, _config(), Nodes(2, 0.5e9, 2))


def test_the_reference_job_is_planned_per_node_from_the_example_tiled(montpellier_store,
                                                                      tmp_path):
    js = str(tmp_path / "reference.json")
    proc = run_mpirecon(["plan", montpellier_store, "--tile-to", "1.18e9", "--nodes", "15",
                         "--memory-per-node", "17GB", "--cores-per-node", "16",
                         "--resolution", "0.4", "--json", js], timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert len(lines) <= 40, proc.stdout
    assert "mirrored copies of the store's 405,937" in proc.stdout
    assert any(line.startswith("chosen: ") for line in lines), proc.stdout
    assert "memory per node: the first (with the server)" in proc.stdout
    assert "time, predicted: the ranks' own stages" in proc.stdout
    plan = json.load(open(js))
    per_node = plan["per_node"]
    assert per_node["nodes"] == 15 and per_node["memory_per_node"] == 17e9
    assert plan["ranks"] == 15 * per_node["ranks_per_node"]
    assert per_node["ranks_per_node"] * per_node["threads"] <= 16
    assert len(per_node["node_peaks"]) == 15 and max(per_node["node_peaks"]) <= 17e9
    assert 1.18e9 <= sum(c["points"] for c in plan["chunks"])
    solve = plan["distributed_solve"]
    assert solve["partition_depth"] <= 11 and solve["slabs"] > 15
    assert per_node["seconds"]["total"] > 0
    assert any(not t["fits"] for t in per_node["tried"])  # 16 one-thread ranks do not fit


def test_a_node_plan_needs_its_memory_and_one_cell(montpellier_store):
    proc = run_mpirecon(["plan", montpellier_store, "--nodes", "2", "--resolution", "0.2"],
                        timeout=120)
    assert proc.returncode == 2 and "--nodes needs --memory-per-node" in proc.stderr
    proc = run_mpirecon(["plan", montpellier_store, "--nodes", "2", "--memory-per-node",
                         "4GB"], timeout=120)
    assert proc.returncode == 2 and "give --resolution" in proc.stderr
    proc = run_mpirecon(["plan", montpellier_store, "--nodes", "2", "--memory-per-node",
                         "4GB", "--resolution", "0.2", "--solver", "open3d"], timeout=120)
    assert proc.returncode == 2 and "--nodes plans the distributed solve" in proc.stderr


def test_the_time_models_constants_are_its_fit():
    with open(os.path.join(REPO, "benchmarks", "results", "time_model_fit.json")) as fh:
        fit = json.load(fh)
    pairs = [(costmodel.CLIENT_SECONDS_PER_SLAB, fit["fitted"]["per_slab_s"]),
             (costmodel.CLIENT_SECONDS_PER_PADDED_CELL, fit["fitted"]["per_padded_cell_s"]),
             (costmodel.CLIENT_SECONDS_PER_PADDED_POINT, fit["fitted"]["per_padded_point_s"]),
             (costmodel.CLIENT_SERIAL_FRACTION, fit["threads"]["serial_fraction"]),
             (costmodel.SERVER_SECONDS_PER_COVERED_CELL,
              fit["rates"]["server_per_covered_cell_s"]),
             (costmodel.SERVER_SECONDS_PER_BOUNDARY, fit["rates"]["server_per_boundary_s"]),
             (costmodel.DIST_SECONDS_PER_POINT, fit["rates"]["rank_per_point_s"])]
    for committed, fitted in pairs:
        assert committed == pytest.approx(fitted, rel=1e-3)
    assert fit["committed_worst_error"] < 0.35
    assert costmodel.thread_factor(1) == 1.0
    assert costmodel.thread_factor(2) == pytest.approx(1 / fit["threads"]["speedup_2"],
                                                       rel=2e-3)
