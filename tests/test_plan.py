"""The plan: memory sizes, the cost model against a measured chunk, the grid chosen for a memory
per rank, `mpirecon plan`, and reconstruct's refusal of a plan that does not fit, before any
point is read."""

import json
import re

import pytest
from conftest import run_mpirecon

from mpirecon.config import PoissonConfig, ReconstructionConfig
from mpirecon.errors import ConfigError
from mpirecon.planning.plan import choose_grid, parse_memory
from mpirecon.store.format import read_meta


@pytest.mark.parametrize("text,value", [("4GB", 4e9), ("4G", 4e9), ("512MiB", 512 * 2**20),
                                        ("1.5 gb", 1.5e9), ("3e9", 3e9), ("100kB", 1e5)])
def test_memory_sizes(text, value):
    assert parse_memory(text) == pytest.approx(value)


@pytest.mark.parametrize("text", ["lots", "4XB", "-1GB", ""])
def test_bad_memory_sizes(text):
    with pytest.raises(ConfigError):
        parse_memory(text)


def test_the_grid_chosen_fits_and_more_memory_needs_fewer_chunks(montpellier_store):
    meta = read_meta(montpellier_store)
    config = ReconstructionConfig(poisson=PoissonConfig(resolution=0.1))
    small_grid, small = choose_grid(meta, config, 2, 0.6e9)
    big_grid, big = choose_grid(meta, config, 2, 3e9)
    assert small.largest_peak <= 0.6e9 and big.largest_peak <= 3e9
    assert big_grid[0] * big_grid[1] < small_grid[0] * small_grid[1]
    assert sorted(c.id for c in small.chunks) == list(range(small_grid[0] * small_grid[1]))
    with pytest.raises(ConfigError, match="no grid up to"):
        choose_grid(meta, config, 2, 1e6)


def test_refused_before_any_point_is_read(montpellier_store, tmp_path, monkeypatch):
    from mpi4py import MPI

    import mpirecon.planning.plan
    import mpirecon.store.reader
    from mpirecon import reconstruct

    def no_points(*args, **kwargs):
        raise AssertionError("a point was read")
    monkeypatch.setattr(mpirecon.planning.plan, "sample_spacing", no_points)
    monkeypatch.setattr(mpirecon.store.reader.StoreReader, "read_box", no_points)
    config = ReconstructionConfig(grid=(2, 2), poisson=PoissonConfig(resolution=0.1),
                                  max_memory_per_rank=200e6)
    out = tmp_path / "m.ply"
    with pytest.raises(ConfigError, match="more than the 0.20 GB per rank"):
        reconstruct(montpellier_store, str(out), config, MPI.COMM_SELF)
    assert not out.exists()


def test_force_runs_a_plan_that_does_not_fit(montpellier_store, tmp_path):
    out = str(tmp_path / "m.ply")
    args = ["reconstruct", montpellier_store, "-o", out, "--grid", "2x2", "--depth", "7",
            "--threads", "1", "--max-memory-per-rank", "100MB"]
    proc = run_mpirecon(args, n=2, timeout=120)
    assert proc.returncode == 2 and "--force" in proc.stderr and "per rank" in proc.stderr
    proc = run_mpirecon(args + ["--force"], n=2, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the default's distributed solve alone is over 100 MB (Open3D's chunks, without the
    # programs, would be too)
    assert re.search("--force: the (distributed solve alone|plan) needs about", proc.stderr)


@pytest.mark.slow
def test_predicted_peak_is_within_15_percent_of_a_measured_chunk(montpellier_store, tmp_path):
    """One chunk alone in its process, at a resolution the model was not fitted at."""
    report = str(tmp_path / "r.json")
    proc = run_mpirecon(["reconstruct", montpellier_store, "--grid", "2x2", "--resolution",
                         "0.25", "--threads", "1", "--chunks", "1", "--workdir",
                         str(tmp_path / "W"), "--report", report, "-q"], timeout=200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.load(open(report))
    predicted = r["resolved"]["predicted"]["1"]
    measured = r["ranks"][0]["peak_rss_bytes"]
    # measured +0.8% and +4.2% (two runs, 2026-12-24; RSS is noisy) and +7.2% triangles; the
    # model's own error predicting a grid and resolution left out of its fit is 11.1%
    # (docs/performance.md): within 15% and 12%
    assert abs(predicted["peak_rss_bytes"] / measured - 1) < 0.15, (predicted, measured)
    assert abs(predicted["triangles"] / r["chunks"][0]["triangles"] - 1) < 0.12


@pytest.mark.slow
def test_the_solvers_processes_and_the_ranks_are_predicted_on_a_run_left_out_of_the_fit(
        montpellier_store, tmp_path):
    """The default distributed solve at a cell size (0.25 m) and a slab count (3) that no run
    of the cost model's fit has (benchmarks/results/solve_scale_example.json: 0.15 to 0.4 m,
    1, 2, 5 and 40 slabs): each process against the plan's prediction, within the error of
    a fit that leaves out a run's near-duplicates (benchmarks/fit_cost_model.py as of
    2026-12-25, the clients of solver patch level 8: clients 16.9%; server 26.9%, the example
    block's ranks 21%) and the measured noise (2%)."""
    from mpirecon.planning.costmodel import distributed_chunk_peaks
    from mpirecon.planning.plan import make_plan

    report = str(tmp_path / "r.json")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", str(tmp_path / "m.ply"),
                         "--grid", "2x2", "--resolution", "0.25", "--threads", "1",
                         "--solver-slabs", "3", "--report", report, "-q"], n=2, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.load(open(report))
    solve, predicted = r["resolved"]["distributed_solve"], r["resolved"]["predicted_solve"]
    errors = {"client": predicted["client_peak_bytes"] / max(solve["client_peak_rss_bytes"]),
              "server": predicted["server_peak_bytes"] / solve["server_peak_rss_bytes"]}
    config = ReconstructionConfig(grid=(2, 2), poisson=PoissonConfig(
        resolution=0.25, slabs=3)).validate()
    plan = make_plan(read_meta(montpellier_store), config, 2)
    own = distributed_chunk_peaks(plan.costs, plan.owners, 2, [c.ix for c in plan.chunks])
    for rank, measured in enumerate(x["peak_rss_bytes"] for x in r["ranks"]):
        errors[f"rank {rank}"] = own[rank] / measured
    # measured 2026-12-25 (level 8): client +2.6%, server +10.7%, ranks +11.7% and +8.1%
    bounds = {"client": 0.19, "server": 0.27, "rank 0": 0.21, "rank 1": 0.21}
    assert all(abs(errors[k] - 1) < bound for k, bound in bounds.items()), errors


def test_plan_command_prints_writes_json_and_draws(montpellier_store, tmp_path):
    from mpirecon.planning.costmodel import slabs_for_parallelism

    js, png = str(tmp_path / "plan.json"), str(tmp_path / "plan.png")
    proc = run_mpirecon(["plan", montpellier_store, "--grid", "3x3", "--resolution", "0.2",
                         "--ranks", "2", "--json", js, "--plot", png,
                         "--solver-server-memory", "2GB"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "peak MB" in proc.stdout and "makespan / mean busy" in proc.stdout
    assert "each process holds: a client about" in proc.stdout
    assert "(it may take 2.00 GB) beside rank 0" in proc.stdout
    plan = json.load(open(js))
    solve = plan["distributed_solve"]
    assert solve["slab_axis"] == "x"   # the example is 150 m across x, 100 m along y
    assert (f"distributed solve: {solve['slabs']} slabs along x over "
            f"2^{solve['partition_depth']} partitions") in proc.stdout
    assert plan["distributed_solve"]["server_memory_bytes"] == 2e9
    assert len(plan["chunks"]) == 9 and {c["rank"] for c in plan["chunks"]} == {0, 1}
    assert all(c["peak_rss_bytes"] > 0 and c["points"] > 0 for c in plan["chunks"])
    from matplotlib.image import imread

    image = imread(png)
    assert image.shape[0] > 300 and image.shape[1] > 300 and image.std() > 0.05
    proc = run_mpirecon(["plan", montpellier_store, "--max-memory-per-rank", "1GB",
                         "--resolution", "0.1", "--ranks", "2", "--solver", "open3d"],
                        timeout=120)
    assert proc.returncode == 0 and "chosen: --grid" in proc.stdout, proc.stderr[-2000:]
    # the distributed solve: its slabs shrink to what the memory per rank leaves
    proc = run_mpirecon(["plan", montpellier_store, "--max-memory-per-rank", "1GB",
                         "--resolution", "0.1", "--ranks", "2"], timeout=120)
    assert proc.returncode == 0 and "chosen: --grid" in proc.stdout, proc.stderr[-2000:]
    # (1.37e6 surface cells: slabs of about PARALLEL_SLAB_CELLS, each within what the 1 GB
    # leaves beside the rank)
    slabs = int(re.search(r"distributed solve: (\d+) slabs", proc.stdout).group(1))
    assert slabs == slabs_for_parallelism(1.37e6) or slabs > 8, proc.stdout
    assert re.search(r"may take 0\.\d\d GB", proc.stdout), proc.stdout
    # ... but not below a client's fixed part: said at once, whatever the grid
    proc = run_mpirecon(["plan", montpellier_store, "--max-memory-per-rank", "500MB",
                         "--resolution", "0.1", "--ranks", "2"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "the distributed solve alone needs about" in proc.stderr
    assert "whatever the grid: use more slabs" in proc.stderr


def test_cost_split_evens_out_predicted_time_on_an_uneven_cloud(tmp_path):
    """A dense district in one corner and sparse land elsewhere: the point-quantile split
    equalises points, the cost split the predicted seconds (points and covered area)."""
    import numpy as np

    from mpirecon.store.ingest import ingest

    rng = np.random.default_rng(0)
    dense = rng.uniform(0, 100, (200_000, 2))
    sparse = rng.uniform(0, 400, (60_000, 2))
    xy = np.vstack([dense, sparse])
    np.save(tmp_path / "u.npy", np.column_stack([xy, np.zeros(len(xy))]))
    store = str(tmp_path / "u.h5")
    ingest([str(tmp_path / "u.npy")], store)
    meta = read_meta(store)
    spread = {}
    for split in ("uniform", "balanced", "cost"):
        config = ReconstructionConfig(grid=(2, 2), split=split,
                                      poisson=PoissonConfig(resolution=0.5))
        from mpirecon.planning.plan import make_plan

        plan = make_plan(meta, config, 4)
        seconds = np.array([c.seconds for c in plan.costs])
        points = np.array([c.points for c in plan.costs])
        spread[split] = (seconds.max() / seconds.mean(), points.max() / points.mean())
    assert spread["balanced"][1] < spread["uniform"][1]  # points evened out
    assert spread["cost"][0] < spread["balanced"][0] and spread["cost"][0] < \
        spread["uniform"][0]  # predicted time evened out


def test_peak_rss_is_the_process_own_not_its_parents():
    """getrusage's ru_maxrss survives exec: a small process started by a 400 MB parent would
    report 400 MB. The report's figure must be the process's own."""
    import subprocess
    import sys

    import numpy as np

    ballast = np.ones(400_000_000 // 8)  # noqa: F841 - the parent's memory
    code = "from mpirecon.parallel.node import peak_rss_bytes; print(peak_rss_bytes())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert int(out) < 200e6


def test_distributed_plan_counts_the_solvers_processes(montpellier_store):
    """With the distributed solve a rank's peak is the larger of its own process's (its chunks'
    points and cut surfaces: no Open3D solve) and an idle rank plus its client (and the server
    on rank 0), never what the whole job holds; a client holds the largest of its
    slabs, whatever their number, so more slabs make it smaller but not below its fixed part;
    the slabs come from the surface and the memory a slab may take, not from the ranks."""
    from mpirecon.planning.costmodel import (
        CLIENT_BASE,
        DIST_RSS_BASE,
        RSS_BASE,
        distributed_chunk_peaks,
        slabs_for_parallelism,
        solve_client_peak,
    )
    from mpirecon.planning.plan import make_plan

    meta = read_meta(montpellier_store)

    def plan(solver, slabs=None, grid=(3, 3), ranks=2, slab_memory=None):
        config = ReconstructionConfig(grid=grid, poisson=PoissonConfig(
            resolution=0.2, solver=solver, slabs=slabs, slab_memory=slab_memory)).validate()
        return make_plan(meta, config, ranks)

    per_chunk = plan("open3d")
    assert per_chunk.solve is None
    default, nine = plan("distributed"), plan("distributed", slabs=9)
    # 3.4e5 surface cells: slabs of about PARALLEL_SLAB_CELLS (a count that deals out evenly), well
    # within memory; --solver-slabs is obeyed
    assert default.solve["slabs"] == slabs_for_parallelism(default.solve["surface_cells"])
    assert nine.solve["slabs"] == 9
    one = plan("distributed", slabs=1)
    assert CLIENT_BASE < nine.solve["client_peak_bytes"] < default.solve["client_peak_bytes"] \
        < one.solve["client_peak_bytes"]
    # rank 0 solves slabs 0, 2, 4, 6, 8 one after the other, beside the server
    assert nine.solve["slabs_per_rank"] == [5, 4]
    assert nine.rank_peaks[0] == pytest.approx(
        RSS_BASE + nine.solve["client_peak_bytes"] + nine.solve["server_peak_bytes"])
    assert nine.rank_peaks[1] == pytest.approx(RSS_BASE + nine.solve["client_peak_bytes"])
    # the slabs never follow the ranks; a smaller memory per slab makes more of them, each
    # client within it
    assert plan("distributed", ranks=7).solve["slabs"] == 2
    assert plan("distributed", ranks=1).solve["slabs"] == 2
    small = plan("distributed", slab_memory=400e6)
    assert small.solve["slabs"] > default.solve["slabs"]
    assert small.solve["client_peak_bytes"] <= 400e6 < solve_client_peak(
        small.solve["surface_cells"], meta.point_count, small.solve["slabs"] - 1)
    assert small.solve_layout == (small.solve["slabs"], small.solve["partition_depth"])
    # 1x1 with one slab: rank 0 has the chunk and the client, below Open3D's solve of
    # the chunk; rank 1 has neither
    single = plan("distributed", grid=(1, 1), slabs=1)
    open3d_single = plan("open3d", grid=(1, 1))
    assert single.rank_peaks[0] == pytest.approx(
        RSS_BASE + single.solve["client_peak_bytes"] + single.solve["server_peak_bytes"])
    assert single.rank_peaks[0] < open3d_single.rank_peaks[0]
    assert single.solve["slabs_per_rank"] == [1, 0] and single.rank_peaks[1] == RSS_BASE
    # a rank's own share: its chunks only (the same chunks on more ranks: less each; a run's
    # measured peaks against the model: test_the_solvers_processes_..._left_out_of_the_fit)
    own = distributed_chunk_peaks(per_chunk.costs, [0] * 9, 1)[0]
    spread = distributed_chunk_peaks(per_chunk.costs, list(range(9)), 9)
    assert max(spread) < own and min(spread) > DIST_RSS_BASE
    # the cut goes a column at a time: a rank with three columns holds one column's cuts
    columns = [c.ix for c in per_chunk.chunks]
    by_column = distributed_chunk_peaks(per_chunk.costs, [0] * 9, 1, columns)[0]
    assert DIST_RSS_BASE < by_column < own


def test_the_slabs_for_parallelism_deal_out_evenly_and_hold_about_the_cells_asked():
    from mpirecon.planning.costmodel import EVEN_DEAL, PARALLEL_SLAB_CELLS, slabs_for_parallelism

    assert slabs_for_parallelism(0) == 2         # even a small block: two ranks busy
    assert slabs_for_parallelism(PARALLEL_SLAB_CELLS) == 2
    assert slabs_for_parallelism(2.2 * PARALLEL_SLAB_CELLS) == 2
    assert slabs_for_parallelism(4.5 * PARALLEL_SLAB_CELLS) == 4   # not 5, dealt 3 + 2
    assert slabs_for_parallelism(14.6 * PARALLEL_SLAB_CELLS) == 16  # 8 copies of the example
    assert slabs_for_parallelism(23 * PARALLEL_SLAB_CELLS) == 24   # the 20 M city: not 32
    assert slabs_for_parallelism(47 * PARALLEL_SLAB_CELLS) == 48
    # whatever the size, the slabs deal out evenly over 1, 2, 4 and 8 ranks and a slab holds
    # within sqrt(2) of PARALLEL_SLAB_CELLS (weak scaling), from 16 slabs' worth within 1.25x
    for i in range(200):
        cells = 2 * PARALLEL_SLAB_CELLS * 2500 ** (i / 199)
        slabs = slabs_for_parallelism(cells)
        assert slabs % EVEN_DEAL == 0 or slabs in (2, 4)
        per_slab = cells / slabs
        spread = 1.25 if cells >= 16 * PARALLEL_SLAB_CELLS else 2 ** 0.5
        assert PARALLEL_SLAB_CELLS / spread - 1 <= per_slab <= spread * PARALLEL_SLAB_CELLS + 1


def test_a_clients_slab_counts_its_points_apart_from_its_cells_and_the_slabs_fit_its_memory():
    """A client holds its largest slab: dense points on the same cells take more (a city at
    4 points a cell took twice the bytes a cell of the example at 1.2); one slab has no
    imbalance; the slabs chosen for a memory keep the client within it, one fewer would not."""
    from mpirecon.planning.costmodel import (
        CLIENT_BASE,
        CLIENT_PER_POINT,
        CLIENT_PER_SURFACE_CELL,
        slabs_for_memory,
        solve_client_peak,
    )

    cells = 4e5
    assert solve_client_peak(cells, 4e5, 1) == pytest.approx(
        CLIENT_BASE + CLIENT_PER_POINT * 4e5 + CLIENT_PER_SURFACE_CELL * cells)
    assert solve_client_peak(cells, 1.6e6, 1) > solve_client_peak(cells, 4e5, 1)
    assert solve_client_peak(cells, 4e5, 8) < solve_client_peak(cells, 4e5, 2)
    for cells, points, memory in [(4e5, 4e5, 1e9), (1.2e7, 5e7, 1e9), (2.7e8, 1.18e9, 1e9),
                                  (1.2e7, 5e7, 4e8), (1e6, 1e5, 2e9)]:
        slabs = slabs_for_memory(cells, points, memory)
        assert solve_client_peak(cells, points, slabs) <= memory
        if slabs > 1:
            assert solve_client_peak(cells, points, slabs - 1) > memory


def test_a_distributed_ranks_peak_is_its_largest_stage():
    """Read (its points, the largest chunk's normals), cut (one column's surfaces and one
    chunk's surface made), finish (its largest chunk's surface trimmed): the rank's peak is
    whichever is largest, and each grows only with its own term."""
    from mpirecon.planning.costmodel import (
        DIST_AFTER_READ_BASE,
        DIST_BYTES_PER_POINT,
        DIST_BYTES_PER_SURFACE_CELL,
        DIST_CUT_BYTES_PER_CHUNK_CELL,
        DIST_FINISH_BYTES_PER_SURFACE_CELL,
        DIST_NORMALS_BYTES_PER_POINT,
        DIST_RSS_BASE,
        distributed_own_peak,
    )

    read = DIST_RSS_BASE + DIST_BYTES_PER_POINT * 1e7 + DIST_NORMALS_BYTES_PER_POINT * 2e6
    assert distributed_own_peak(1e7, 2e6, 1e5, 1e4) == pytest.approx(read)
    # few points, one large chunk alone in its column: the finish
    finish = DIST_AFTER_READ_BASE + DIST_FINISH_BYTES_PER_SURFACE_CELL * 3.2e5
    assert distributed_own_peak(1e5, 1e4, 3.2e5, 3.2e5) == pytest.approx(finish)
    cut = DIST_AFTER_READ_BASE + DIST_BYTES_PER_SURFACE_CELL * 5e6 \
        + DIST_CUT_BYTES_PER_CHUNK_CELL * 1e5
    assert distributed_own_peak(1e5, 1e4, 5e6, 1e5) == pytest.approx(cut)
    assert distributed_own_peak(2e7, 2e6, 1e5, 1e4) > distributed_own_peak(1e7, 2e6, 1e5, 1e4)


def test_a_plan_whose_slabs_cannot_keep_a_client_within_its_memory_says_why(
        montpellier_store, monkeypatch, caplog):
    """The server's memory caps the partitions' depth, so the slabs: where the memory per slab
    asks for more than the layout allows, the plan warns, with the client's predicted peak."""
    import mpirecon.planning.plan as plan_module
    from mpirecon.planning.plan import make_plan

    meta = read_meta(montpellier_store)

    def plan(slab_memory, server_memory=None):
        config = ReconstructionConfig(grid=(2, 2), poisson=PoissonConfig(
            resolution=0.2, solver="distributed", slab_memory=slab_memory,
            server_memory=server_memory)).validate()
        return make_plan(meta, config, 2)

    with caplog.at_level("WARNING", logger="mpirecon.planning.plan"):
        fits = plan(400e6)
    assert fits.solve["client_peak_bytes"] <= 400e6 and "more than" not in caplog.text
    # a server allowed just what the shallowest partitions (2^6) need stops them there: the
    # model's own figure for this store (a server allowed nothing gets that layout), not a
    # constant that every refit of the model moves
    shallowest = plan(280e6, server_memory=1.0).solve
    assert shallowest["partition_depth"] == 6
    monkeypatch.setattr(plan_module, "SERVER_MEMORY", shallowest["server_peak_bytes"] * 1.01)
    caplog.clear()
    with caplog.at_level("WARNING", logger="mpirecon.planning.plan"):
        capped = plan(280e6)
    assert capped.solve["partition_depth"] == 6
    assert capped.solve["client_peak_bytes"] > 280e6
    assert "more than the 0.28 GB a slab may take" in caplog.text
    assert f"{capped.solve['slabs']} slabs over 2^6 partitions" in caplog.text
    assert "--solver-server-memory" in caplog.text
    # a server allowed more lets the partitions deepen, and the slabs follow the memory again
    caplog.clear()
    with caplog.at_level("WARNING", logger="mpirecon.planning.plan"):
        freed = plan(280e6, server_memory=1e9)
    assert freed.solve["partition_depth"] > 6 and freed.solve["slabs"] > capped.solve["slabs"]
    assert freed.solve["server_memory_bytes"] == 1e9
    assert freed.solve["client_peak_bytes"] <= 280e6 and "more than" not in caplog.text


def test_the_server_memory_must_be_a_positive_size():
    with pytest.raises(ConfigError, match="poisson.server_memory must be a positive size") as e:
        PoissonConfig(server_memory=0).validate()
    assert e.value.for_command_line().startswith("--solver-server-memory must be")


def test_a_plan_whose_server_passes_its_memory_says_so(montpellier_store, caplog):
    from mpirecon.planning.plan import make_plan

    meta = read_meta(montpellier_store)
    config = ReconstructionConfig(grid=(2, 2), poisson=PoissonConfig(
        resolution=0.2, solver="distributed", server_memory=50e6)).validate()
    with caplog.at_level("WARNING", logger="mpirecon.planning.plan"):
        plan = make_plan(meta, config, 2)
    # no layout keeps a server under its fixed part: the shallowest is taken, and said
    assert plan.solve["partition_depth"] == 6 and plan.solve["server_peak_bytes"] > 50e6
    assert "the distributed solve's server may take" in caplog.text
    assert "more than the 0.05 GB it may take (--solver-server-memory)" in caplog.text


def test_too_few_slabs_at_the_solvers_deepest_partitions_blame_the_data_not_the_server():
    from types import SimpleNamespace

    from mpirecon.planning.plan import _why_slabs_too_few

    solve = {"slabs": 3000, "partition_depth": 12, "slab_memory_bytes": 5e8,
             "server_memory_bytes": 1e9}
    config = ReconstructionConfig(poisson=PoissonConfig())
    deepest = _why_slabs_too_few(SimpleNamespace(solve=solve), config)
    assert "2^12 partitions, the solver's most" in deepest and "server" not in deepest
    stopped = _why_slabs_too_few(SimpleNamespace(solve=dict(solve, partition_depth=9)), config)
    assert "a larger --solver-server-memory gives more" in stopped


def test_a_plan_for_480_ranks_reads_in_a_screen_and_keeps_every_figure_in_its_json(
        montpellier_store, tmp_path):
    """Past LISTED_ROWS chunks and LISTED_RANKS ranks the plan summarises: min, median, max
    and the worst by name; --json holds every chunk and rank, --full prints them (issue 42:
    480 ranks printed 487 lines, the longest 2,945 characters)."""
    js = str(tmp_path / "plan.json")
    args = ["plan", montpellier_store, "--grid", "24x20", "--ranks", "480", "--depth", "9"]
    proc = run_mpirecon([*args, "--json", js], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert len(lines) <= 40 and max(map(len, lines)) <= 200, (len(lines), proc.stdout)
    assert "(the 24 slowest chunks of 480; every chunk and rank: --json FILE or --full)" \
        in proc.stdout
    text = " ".join(line.strip() for line in lines)  # prose is folded at 100 characters
    assert "per rank: peak min " in text and "over 480 (highest: rank " in text
    plan = json.load(open(js))
    assert len(plan["chunks"]) == 480 and len(plan["rank_peaks"]) == 480
    busy = plan["rank_busy_seconds"]
    assert len(busy) == 480
    worst = max(range(480), key=busy.__getitem__)
    assert f"max {busy[worst]:.1f} s (one thread) over 480 (highest: rank {worst} " in text
    full = run_mpirecon([*args, "--full"], timeout=120)
    rows = [line.split()[0] for line in full.stdout.splitlines()
            if len(line.split()) == 7 and "," in line.split()[1]]  # chunk ix,iy rank ...
    assert full.returncode == 0 and rows == [str(c) for c in range(480)]
    small = run_mpirecon(["plan", montpellier_store, "--grid", "2x2", "--ranks", "4"],
                         timeout=120)
    assert re.search(r"^per rank: peak( \d+){4} MB$", small.stdout, re.M), small.stdout
    assert "median" not in small.stdout


def test_a_report_of_480_ranks_is_summarised_unless_full(tmp_path, capsys):
    from mpirecon.cli.report import report_cli

    ranks = [{"rank": r, "chunks": [r], "busy_seconds": 10.0 + r % 7,
              "peak_rss_bytes": (400 + r) * 10**6} for r in range(480)]
    chunks = [{"id": c, "status": "failed" if c < 30 else "done", "message": "boom"}
              for c in range(480)]
    report = {"output": "m.ply", "ranks_used": 480, "ranks": ranks, "chunks": chunks,
              "totals": {"vertices": 1, "triangles": 1, "chunks": 480, "chunks_done": 450,
                         "chunks_empty": 0, "chunks_failed": 30, "seconds": 1.0}}
    path = tmp_path / "r.json"
    path.write_text(json.dumps(report))
    report_cli(str(path), None)
    short = capsys.readouterr().out.splitlines()
    assert len(short) < 35 and max(map(len, short)) < 200
    assert "  ... and 6 more failed chunks (--full lists them)" in short
    assert any("max 879 MB over 480 (highest: rank 479 879" in line for line in short)
    report_cli(str(path), None, full=True)
    assert len(capsys.readouterr().out.splitlines()) == 1 + 30 + 480
    proc = run_mpirecon(["report", str(path), "--full"], timeout=120)  # the flag, as typed
    assert proc.returncode == 0 and len(proc.stdout.splitlines()) == 1 + 30 + 480


def test_a_plan_of_thin_slabs_says_how_much_their_padding_reads(montpellier_store, caplog):
    """Each client reads its slab and 4 partitions on each side: the plan says how many times
    the survey's points the clients read (slabs.padded_over_own, within 1% of what the
    rehearsal's clients logged, tests/test_reference_projection.py), and warns where thin
    slabs make that more than PADDED_WARNING, since its models count a slab's own points."""
    from mpirecon.planning.plan import PADDED_WARNING, make_plan
    from mpirecon.poissonrecon.slabs import (
        padded_over_own,
        slab_axis,
        solver_lattice,
        spanned_partitions,
    )

    meta = read_meta(montpellier_store)

    def plan(slabs=None):
        config = ReconstructionConfig(grid=(2, 2), poisson=PoissonConfig(
            resolution=0.2, solver="distributed", slabs=slabs)).validate()
        caplog.clear()
        with caplog.at_level("WARNING", logger="mpirecon.planning.plan"):
            return make_plan(meta, config, 2).solve

    default, thin = plan(), plan(400)
    lattice = solver_lattice(meta.bbox, 0.2, tuple(meta.bbox[:3]))
    for solve in (default, thin):
        spanned = spanned_partitions(meta.bbox, lattice, solve["partition_depth"],
                                     slab_axis(meta.bbox))
        assert solve["padded_over_own"] == pytest.approx(
            padded_over_own(spanned, solve["slabs"]), abs=1e-3)
    assert default["padded_over_own"] < PADDED_WARNING < thin["padded_over_own"]
    assert f"the {thin['slabs']} slabs are thin" in caplog.text
    assert f"{thin['padded_over_own']:.1f} times the survey's points" in caplog.text
    plan()
    assert "are thin" not in caplog.text
