"""Bad input under ``mpirun -n 2``: a one-line error, a non-zero exit, no output, in seconds."""

import os
import time

import h5py
import numpy as np
import pytest
from conftest import run_mpirecon


def assert_clean_failure(proc, out_path, started, pattern, status=2):
    """Failed with the README's exit status (2: bad input or configuration), one error line
    that names the cause, in under a minute, with nothing written."""
    assert proc.returncode == status, (proc.returncode, proc.stdout + proc.stderr)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("mpirecon: error:")]
    assert errors, proc.stderr
    assert pattern in errors[0], errors[0]
    assert len(errors[0]) < 400
    assert time.monotonic() - started < 60
    assert not os.path.exists(out_path)
    leftovers = [f for f in os.listdir(os.path.dirname(out_path)) if ".tmp-" in f]
    assert not leftovers


@pytest.fixture
def no_index_store(montpellier_store, tmp_path):
    import shutil
    path = tmp_path / "noindex.h5"
    shutil.copy(montpellier_store, path)
    with h5py.File(path, "a") as f:
        del f["index"]
    return str(path)


@pytest.mark.parametrize("extra,pattern", [
    (["--grid", "0x3"], "grid"),
    (["--grid", "banana"], "grid"),
    (["--overlap", "-0.1"], "overlap"),
    (["--overlap", "0.6"], "overlap"),
    (["--depth", "0"], "depth"),
    (["--depth", "17"], "depth"),
    (["--depth", "nine"], "depth"),
    (["--depth", "8", "--resolution", "0.5"], "not allowed with"),
    (["--method", "nope"], "method"),
    (["--merge", "glue"], "merge"),
    (["--seam-tolerance", "-1"], "seam-tolerance"),
    (["--method", "bpa", "--ball-radius", "0"], "ball-radius"),
    (["--method", "bpa", "--ball-radius", "0.5,-1"], "ball-radius"),
    (["--method", "alpha", "--alpha", "-0.2"], "alpha"),
    (["--resolution", "0"], "resolution"),
    (["--resolution", "-1"], "resolution"),
    (["--normals", "radius"], "normal-radius"),
    (["--orient", "sensor"], "sensor"),
    (["--sensor", "1,2"], "X,Y,Z"),
    (["--weld-tolerance", "-1"], "weld-tolerance"),
    (["--on-chunk-error", "ignore"], "on-chunk-error"),
])
def test_bad_flags(montpellier_store, tmp_path, extra, pattern):
    out = str(tmp_path / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", out, *extra], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, pattern)


def test_missing_store(tmp_path):
    out = str(tmp_path / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", str(tmp_path / "nope.h5"), "-o", out], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, "no such file")


def test_store_without_index(no_index_store, tmp_path):
    out = str(tmp_path / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", no_index_store, "-o", out], n=2, timeout=60)
    assert_clean_failure(proc, out, t0, "no cell index")


def test_output_directory_missing(montpellier_store, tmp_path):
    out = str(tmp_path / "nodir" / "mesh.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", out], n=2, timeout=60)
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert time.monotonic() - t0 < 60 and not os.path.exists(out)


@pytest.mark.parametrize("name,content,pattern", [
    ("points.foo", "1 2 3\n", "unsupported format"),
    ("empty.xyz", "", "no points"),
    ("missing.laz", None, "no such file"),
])
def test_ingest_bad_inputs(tmp_path, name, content, pattern):
    src = tmp_path / name
    if content is not None:
        src.write_text(content)
    out = str(tmp_path / "store.h5")
    t0 = time.monotonic()
    proc = run_mpirecon(["ingest", str(src), "-o", out], timeout=60)
    assert_clean_failure(proc, out, t0, pattern)


def test_ingest_on_two_ranks_and_info(tmp_path):
    np.save(tmp_path / "p.npy", np.random.default_rng(0).uniform(0, 1, (100, 3)))
    np.save(tmp_path / "q.npy", np.random.default_rng(1).uniform(0, 1, (50, 3)))
    out = str(tmp_path / "store.h5")
    proc = run_mpirecon(["ingest", str(tmp_path / "p.npy"), str(tmp_path / "q.npy"), "-o", out,
                         "--batch", "30"], n=2, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "150 points" in proc.stdout
    info = run_mpirecon(["info", out], timeout=60)
    assert info.returncode == 0, info.stderr
    for text in ("points        150", "bounding box", "cell grid", "p.npy: 100 points",
                 "points per cell:", "format version 1"):
        assert text in info.stdout, info.stdout


def test_info_on_a_bad_store(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    proc = run_mpirecon(["info", str(bad)], timeout=60)
    assert proc.returncode == 2 and "not a readable HDF5 file" in proc.stderr


def test_evaluate_prints_the_figures(tmp_path):
    import json

    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 20, 6000), rng.uniform(0, 10, 6000)
    np.save(tmp_path / "t.npy", np.column_stack([x, y, 0.3 * np.sin(x / 3)]))
    store, mesh = str(tmp_path / "t.h5"), str(tmp_path / "t.ply")
    assert run_mpirecon(["ingest", str(tmp_path / "t.npy"), "-o", store]).returncode == 0
    proc = run_mpirecon(["reconstruct", store, "-o", mesh, "--grid", "2x1", "--depth", "6"], n=1)
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = run_mpirecon(["evaluate", mesh, store, "--grid", "2x1"])
    assert proc.returncode == 0, proc.stderr[-2000:]
    figures = json.loads(proc.stdout)
    assert figures["triangles"] > 1000 and figures["distance_mean"] < 0.05
    assert {"boundary_edges", "non_manifold_edges", "boundary_edges_near_seams"} <= set(figures)


def line_and_plane_store(tmp_path):
    """A noisy plane over x 0..8 and, over x 12..20, points on one straight line: the second
    chunk of a 2x1 grid is collinear."""
    from mpirecon.store.ingest import ingest

    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(0, 8, 6000), rng.uniform(0, 10, 6000),
                             rng.normal(0, 0.01, 6000)])
    line = np.column_stack([np.linspace(12, 20, 400), np.full(400, 5.0), np.zeros(400)])
    np.save(tmp_path / "pts.npy", np.concatenate([plane, line]) + [700000, 6e6, 10])
    ingest([str(tmp_path / "pts.npy")], str(tmp_path / "pts.h5"))
    return str(tmp_path / "pts.h5")


@pytest.mark.parametrize("method", ["alpha", "poisson", "bpa"])
def test_a_collinear_chunk_is_reported_and_the_others_written(tmp_path, method):
    store = line_and_plane_store(tmp_path)
    out, report = str(tmp_path / "m.ply"), str(tmp_path / "r.json")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", store, "-o", out, "--grid", "2x1", "--method", method,
                         "--resolution", "0.1", "--threads", "1", "--report", report],
                        n=2, timeout=120)
    assert time.monotonic() - t0 < 90
    import json
    chunks = json.load(open(report))["chunks"]
    assert chunks[0]["status"] == "done" and chunks[0]["triangles"] > 1000
    assert chunks[1]["status"] == "failed" and "collinear" in chunks[1]["message"]
    assert proc.returncode == 3, proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("mpirecon: error:")]
    assert "1 of 2 chunks could not be meshed" in errors[0], errors
    assert b"INCOMPLETE" in open(out, "rb").read(300)


def test_strict_mode_writes_nothing_when_a_chunk_fails(tmp_path):
    store = line_and_plane_store(tmp_path)
    out = str(tmp_path / "m.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", store, "-o", out, "--grid", "2x1", "--method", "alpha",
                         "--on-chunk-error", "fail", "--threads", "1"], n=2, timeout=120)
    assert_clean_failure(proc, out, t0, "chunk 1", status=3)


def test_too_fine_a_resolution_is_warned_with_its_cost(tmp_path):
    store = line_and_plane_store(tmp_path)
    proc = run_mpirecon(["reconstruct", store, "-o", str(tmp_path / "m.ply"), "--grid", "1x1",
                         "--resolution", "0.02", "--threads", "1"], n=2, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    warning = [ln for ln in proc.stderr.splitlines() if "finer than" in ln]
    assert warning and "triangles" in warning[0] and "GB" in warning[0], proc.stderr[-2000:]


def test_config_file_fills_in_flags_and_the_command_line_wins(montpellier_store, tmp_path):
    import json

    toml = tmp_path / "run.toml"
    toml.write_text('grid = "2x2"\ndepth = 7\nthreads = 1\nmerge = "crop"\n'
                    'drop-classes = [64]\n')
    out, report = str(tmp_path / "m.ply"), str(tmp_path / "r.json")
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", out, "--config", str(toml),
                         "--merge", "zip", "--resolution", "0.4", "--report", report],
                        n=2, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    c = json.load(open(report))["configuration"]
    assert c["grid"] == "2x2" and c["threads"] == 1 and c["filters"]["drop_classes"] == [64]
    assert c["merge"] == "zip"  # the command line wins
    assert c["poisson"]["resolution"] == 0.4 and c["poisson"]["depth"] is None


@pytest.mark.parametrize("content,pattern", [
    ('gird = "2x2"\n', "unknown keys gird"),
    ('grid = "2x2\n', "not valid TOML"),
    ('grid = "banana"\n', "grid"),
])
def test_bad_config_files(montpellier_store, tmp_path, content, pattern):
    toml = tmp_path / "run.toml"
    toml.write_text(content)
    out = str(tmp_path / "m.ply")
    t0 = time.monotonic()
    proc = run_mpirecon(["reconstruct", montpellier_store, "-o", out, "--config", str(toml)],
                        n=2, timeout=60)
    assert_clean_failure(proc, out, t0, pattern)


def test_usage_errors_say_error_once_and_a_missing_tile_is_named(tmp_path):
    proc = run_mpirecon(["reconstruct", "--grid", "2x2"], n=2, timeout=60)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if "error" in line]
    assert lines == ["mpirecon: error: reconstruct: the following arguments are required: "
                     "STORE|POINTS"], proc.stderr
    tile = os.path.join(os.path.dirname(__file__), "data", "autzen_trim.laz")
    out = str(tmp_path / "m.ply")
    started = time.monotonic()
    proc = run_mpirecon(["reconstruct", tile, str(tmp_path / "gone.laz"), "-o", out], n=2,
                        timeout=60)
    assert_clean_failure(proc, out, started, f"{tmp_path / 'gone.laz'}: no such file")
    assert not os.path.exists(tmp_path / "m.store.h5")  # no store half-made either
    proc = run_mpirecon(["--version"], timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("mpirecon 0.")


def test_config_files_without_a_toml_reader_say_what_to_install(monkeypatch):
    import sys

    from mpirecon.cli.reconstruct import toml_reader
    from mpirecon.errors import ConfigError

    assert hasattr(toml_reader(), "TOMLDecodeError")
    monkeypatch.setitem(sys.modules, "tomllib", None)  # Python before 3.11 ...
    monkeypatch.setitem(sys.modules, "tomli", None)    # ... without the backport
    with pytest.raises(ConfigError, match="pip install tomli"):
        toml_reader()


def test_every_reconstruct_flag_has_help_in_the_readmes_groups():
    import re

    from mpirecon.cli.main import build_parser

    rec = build_parser().reconstruct_parser
    groups = {g.title: g for g in rec._action_groups}
    # the groups the README names, in its words
    readme = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                               "README.md")).read()
    listed = re.search(r"groups \(([^)]*)\)", readme).group(1)
    for title in ("outputs", "chunks", "poisson", "normals", "seams", "points", "runs"):
        assert title in groups and title in listed, (title, listed)
    loose = [a.option_strings for a in groups["options"]._group_actions
             if a.option_strings and a.dest not in ("help", "verbose", "quiet")]
    assert loose == []  # every flag of its own sits in a group
    for action in rec._actions:
        if action.option_strings and action.dest != "help":
            assert action.help and len(action.help) > 10, action.option_strings


def test_docs_usage_names_every_flag_of_every_command():
    """docs/usage.md is where a user looks a flag up: every command's every flag is there (as
    itself or as its short form)."""
    import re

    from mpirecon.cli.main import build_parser

    doc = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                            "docs", "usage.md")).read()
    commands = next(a for a in build_parser()._actions if hasattr(a, "choices")
                    and isinstance(a.choices, dict)).choices
    missing = []
    for name, parser in commands.items():
        for action in parser._actions:
            if action.dest == "help" or not action.option_strings:
                continue
            if not any(re.search(re.escape(o) + r"(?![\w-])", doc) for o in action.option_strings):
                missing.append(f"{name} {'/'.join(action.option_strings)}")
    assert len(commands) >= 8 and missing == []


# flags that two commands declare each for itself, because they mean something else there
OWN_MEANING = {
    "-o": "each command's own output", "--output": "each command's own output",
    "-v": "before and after the command", "--verbose": "before and after the command",
    "-q": "before and after the command", "--quiet": "before and after the command",
    "--grid": "evaluate: the chunks to compare by; plan: none means chosen",
    "--threads": "ingest: LAZ decoding threads",
    "--max-memory-per-rank": "plan: choose the grid that fits; reconstruct: refuse",
    "--min-coverage": "merge: default the run's own",
    "--full": "plan's chunks and ranks, report's ranks", "--plot": "a plan, a timeline",
}


def test_each_flag_is_declared_once():
    """A flag of the configuration is declared by its field alone (config.flag: flag, help,
    group, reader) and the parsers are made from it; a flag that several commands share
    otherwise is declared in cli/flags.py (one help text); any other flag declared twice must
    mean something else in each place (OWN_MEANING)."""
    import ast
    import collections

    from mpirecon.cli.main import build_parser
    from mpirecon.config import config_flags

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cli = os.path.join(repo, "mpirecon", "cli")
    where = collections.defaultdict(list)
    sources = [(name, os.path.join(cli, name)) for name in sorted(os.listdir(cli))
               if name.endswith(".py")]
    for name, path in [*sources, ("config.py", os.path.join(repo, "mpirecon", "config.py"))]:
        for node in ast.walk(ast.parse(open(path).read())):
            if not isinstance(node, ast.Call):
                continue
            called = getattr(node.func, "attr", getattr(node.func, "id", ""))
            if called in ("add_argument", "flag"):
                for arg in node.args:
                    if isinstance(arg, ast.Constant) and str(arg.value).startswith("-"):
                        where[arg.value].append(f"{name}:{node.lineno}")
    twice = {flag: places for flag, places in where.items()
             if len(places) > 1 and flag not in OWN_MEANING}
    assert twice == {}
    declared = config_flags()
    assert all(where[f] == [p for p in where[f] if p.startswith("config.py")]
               for f in declared if f not in OWN_MEANING), "a configuration flag in cli/"
    assert len(where["--solver-slabs"]) == 1 and where["--report"][0].startswith("flags.py")
    # reconstruct and plan take each shared flag with its field's help and default
    parser = build_parser()
    plan = next(a for a in parser._subparsers._group_actions[0].choices["plan"]._actions
                if "--solver-slabs" in a.option_strings)
    rec = next(a for a in parser.reconstruct_parser._actions
               if "--solver-slabs" in a.option_strings)
    field = declared["--solver-slabs"][1]
    assert plan.help == rec.help == field.metadata["help"] and plan.default == field.default
