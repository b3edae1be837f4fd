"""The package's layers: every module belongs to one, lower layers never import higher ones, and
only the command line names MPI.COMM_WORLD or ends the process."""

import ast
import os
import re

from conftest import REPO

PACKAGE = os.path.join(REPO, "mpirecon")
# lowest first; a module may import its own layer and the ones before it (the version, errors,
# config and atomic are for everyone)
LAYERS = ["_version", "errors", "config", "atomic", "geometry", "parallel", "store", "context",
          "surface", "merge",
          "poissonrecon", "planning", "output", "run", "cli"]


def modules():
    for folder, _, files in os.walk(PACKAGE):
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                parts = os.path.relpath(path, PACKAGE)[:-3].split(os.sep)
                yield path, parts


def layer_of(parts: list[str]) -> str | None:
    """The layer of a module given as its parts below mpirecon (None: the package itself)."""
    head = parts[0]
    return head if head in LAYERS else None


def imported(path: str, parts: list[str]):
    """(line, parts below mpirecon) of every mpirecon module this one imports."""
    tree = ast.parse(open(path).read())
    package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)] if node.level > 1 else package
                target = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "mpirecon":
                target = node.module.split(".")[1:]
            else:
                continue
            names = [a.name for a in node.names]
            # "from . import x": x may be a module of the package
            if not node.module:
                for name in names:
                    yield node.lineno, target + [name]
            elif target:
                yield node.lineno, target
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "mpirecon":
                    yield node.lineno, alias.name.split(".")[1:]


def test_every_module_is_in_a_layer():
    loose = [os.path.relpath(p, REPO) for p, parts in modules()
             if layer_of(parts) is None and parts[0] not in ("__init__", "__main__")]
    assert loose == []


def test_lower_layers_never_import_higher_ones():
    wrong = []
    for path, parts in modules():
        own = layer_of(parts)
        if own is None:  # the package's __init__ (the lazy public API) and __main__
            continue
        for line, target in imported(path, parts):
            theirs = layer_of(target) if target else None
            if theirs is None:  # the package itself: its lazy public API is above every layer
                wrong.append(f"{os.path.relpath(path, REPO)}:{line} imports mpirecon.{target}")
            elif LAYERS.index(theirs) > LAYERS.index(own):
                wrong.append(f"{os.path.relpath(path, REPO)}:{line} ({own}) imports "
                             f"{'.'.join(target)} ({theirs})")
    assert wrong == []


def test_the_test_sees_a_wrong_import(tmp_path):
    """The check above is not vacuous: a geometry module that imports the pipeline is caught."""
    path = tmp_path / "bad.py"
    path.write_text("from ..run.pipeline import reconstruct\nfrom . import mesh\n")
    found = list(imported(str(path), ["geometry", "bad"]))
    assert found == [(1, ["run", "pipeline"]), (2, ["geometry", "mesh"])]
    assert LAYERS.index(layer_of(found[0][1])) > LAYERS.index("geometry")


def test_only_the_command_line_names_the_world_or_ends_the_process():
    named = []
    for path, parts in modules():
        if parts[0] in ("cli", "__main__"):
            continue
        text = open(path).read()
        for word in (r"(?<![A-Z_])COMM_WORLD", r"\.Abort\(", r"sys\.exit\(", r"MPI\.Finalize"):
            if re.search(word, text):
                named.append(f"{os.path.relpath(path, REPO)}: {word}")
    assert named == []


def open3d_imports(path: str) -> list[int]:
    """The lines of ``path`` that import open3d (a module of it, or a name from it)."""
    lines = []
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names = [node.module or ""]
        else:
            continue
        if any(name.split(".")[0] == "open3d" for name in names):
            lines.append(node.lineno)
    return lines


def test_open3d_is_imported_in_one_module_only():
    """Open3D is an optional engine (surface/engine.py): no other module imports it, so the
    default path cannot come to need it by an import added elsewhere."""
    found = {os.path.relpath(path, REPO): lines for path, parts in modules()
             if (lines := open3d_imports(path))}
    assert list(found) == [os.path.join("mpirecon", "surface", "engine.py")], found


def test_the_open3d_check_sees_an_import(tmp_path):
    path = tmp_path / "engine.py"
    path.write_text("import open3d as o3d\nfrom open3d.geometry import PointCloud\nimport numpy\n")
    assert open3d_imports(str(path)) == [1, 2]


def test_the_version_is_said_once_for_the_package_and_once_for_pip():
    from mpirecon import __version__
    from mpirecon.cli.reconstruct import toml_reader

    with open(os.path.join(REPO, "pyproject.toml"), "rb") as fh:
        assert toml_reader().load(fh)["project"]["version"] == __version__
    sayers = [os.path.relpath(p, REPO) for p, _ in modules()
              if re.search(r"^__version__ = ", open(p).read(), re.M)]
    assert sayers == ["mpirecon/_version.py"]


def test_no_function_is_longer_than_80_lines_but_the_argument_parser():
    long = []
    for path, parts in modules():
        for node in ast.walk(ast.parse(open(path).read())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > 80 and (parts, node.name) != (["cli", "reconstruct"], "add_parser"):
                    long.append(f"{'/'.join(parts)}.py:{node.lineno} {node.name}: {lines}")
    assert long == []


def test_the_run_record_is_typed_and_serialised_once():
    """What the report says a run resolved to is one typed record on the run context: every
    field the report's ``resolved`` holds is declared there, the figures a run always has are
    in it even when unknown, the optional ones only once learnt; no module writes a loose
    ``resolved`` or ``notes`` dict."""
    from dataclasses import fields

    from mpirecon.context import RunRecord
    from mpirecon.geometry.run import RunGeometry

    empty = RunRecord().as_dict()
    assert set(empty) == set(RunRecord.ALWAYS) and all(v is None for v in empty.values())
    geometry = RunGeometry(0.2, (0.0, 0.0, 0.0), 1.0, None, 0.3, 0.03, ([0, 1], [0, 1]),
                           (0.0, 0.0, 0.0))
    record = RunRecord(geometry=geometry, threads_per_rank=2, solver={"used": "open3d"})
    out = record.as_dict()
    assert out["cell"] == 0.2 and out["grid_lines"] == {"x": [0.0, 1.0], "y": [0.0, 1.0]}
    assert out["solver"] == {"used": "open3d"} and "distributed_solve" not in out
    assert "geometry" not in out
    declared = {f.name for f in fields(RunRecord)} - {"geometry"}
    assert set(out) <= declared | set(geometry.resolved())
    loose = re.compile(r"\b(resolved|notes)\[[^]]+\]\s*=|\b(resolved|notes)\.(update|pop)\(")
    writers = [os.path.relpath(path, REPO) for path, _ in modules()
               if loose.search(open(path).read())]
    assert writers == [], writers
