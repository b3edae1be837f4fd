import pytest

from mpirecon.config import (
    AlphaConfig,
    BallPivotingConfig,
    NormalsConfig,
    PoissonConfig,
    ReconstructionConfig,
)
from mpirecon.errors import ConfigError


@pytest.mark.parametrize("kwargs", [
    {"grid": (0, 3)}, {"overlap": -0.1}, {"overlap": 0.6}, {"threads": 0},
    {"poisson": PoissonConfig(depth=0)}, {"poisson": PoissonConfig(depth=17)},
    {"poisson": PoissonConfig(depth=8, resolution=0.5)},
    {"poisson": PoissonConfig(resolution=0.0)}, {"poisson": PoissonConfig(resolution=-1.0)},
    {"poisson": PoissonConfig(density_quantile=1.0)}, {"method": "marching-cubes"},
    {"bpa": BallPivotingConfig(radii=(0.5, -1.0))}, {"bpa": BallPivotingConfig(radii=())},
    {"bpa": BallPivotingConfig(radii=(0.0,))}, {"bpa": BallPivotingConfig(clustering=100)},
    {"bpa": BallPivotingConfig(angle_threshold=0)}, {"alpha": AlphaConfig(alpha=0.0)},
    {"alpha": AlphaConfig(alpha=-2.0)}, {"normals": NormalsConfig(neighbourhood="radius")},
    {"normals": NormalsConfig(neighbourhood="hybrid", radius=-1.0)},
    {"normals": NormalsConfig(orient="sensor")}, {"normals": NormalsConfig(orient="down")},
    {"weld_tolerance": -0.1},
])
def test_bad_values_raise_config_error(kwargs):
    with pytest.raises(ConfigError):
        ReconstructionConfig(**kwargs).validate()


def test_defaults_validate_and_serialise():
    config = ReconstructionConfig(grid=(3, 2)).validate()
    d = config.as_dict()
    assert d["grid"] == "3x2" and d["overlap"] == 0.05 and d["poisson"]["density_quantile"] > 0


def test_package_exports_the_embedding_api_without_starting_mpi():
    import subprocess
    import sys

    code = ("import sys, mpirecon\n"
            "from mpirecon import ReconstructionConfig, MpireconError\n"
            "assert 'mpi4py.MPI' not in sys.modules and 'open3d' not in sys.modules\n"
            "from mpirecon import reconstruct\n"
            "assert callable(reconstruct)\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_messages_name_the_field_in_the_api_and_the_flag_on_the_command_line():
    import pickle

    with pytest.raises(ConfigError) as caught:
        NormalsConfig(k=2).validate()
    assert str(caught.value) == "normals.k must be between 3 and 1000, got 2"
    assert caught.value.for_command_line() == "--knn must be between 3 and 1000, got 2"
    with pytest.raises(ConfigError) as caught:
        PoissonConfig(depth=8, resolution=0.5).validate()
    assert str(caught.value).startswith("poisson.depth and poisson.resolution are mutually")
    # both travel between ranks (errors are pickled to be raised on every rank)
    again = pickle.loads(pickle.dumps(caught.value))
    assert again.for_command_line().startswith("--depth and --resolution are mutually")


def test_the_example_config_file_gives_its_settings():
    import os

    from conftest import REPO

    from mpirecon.cli.main import build_parser
    from mpirecon.cli.reconstruct import config_from_args, parse_with_config_file

    example = os.path.join(REPO, "examples", "run.toml")
    args = parse_with_config_file(build_parser(), ["reconstruct", "s.h5", "-o", "m.ply",
                                                   "--config", example, "--depth", "9"])
    config = config_from_args(args)
    assert config.grid == (6, 6) and config.split == "cost"
    assert config.poisson.depth == 9  # the command line wins over the file's 10
    assert config.filters.drop_classes == (7, 18) and config.max_memory_per_rank == 8e9
    assert config.min_coverage == 0.5 and args.report == "city-report.json"


def test_every_flag_of_every_command_says_what_it_does():
    from mpirecon.cli.main import build_parser

    parser = build_parser()
    missing = []
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            if action.help is None and action.dest not in ("help", "verbose", "quiet"):
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert missing == []


def test_the_solvers_memory_flags_reach_the_config():
    from mpirecon.cli.main import build_parser
    from mpirecon.cli.reconstruct import config_from_args, parse_with_config_file

    args = parse_with_config_file(build_parser(), [
        "reconstruct", "s.h5", "-o", "m.ply", "--solver-slab-memory", "700MB",
        "--solver-server-memory", "16GB"])
    config = config_from_args(args)
    assert config.poisson.slab_memory == 700e6 and config.poisson.server_memory == 16e9
    args = parse_with_config_file(build_parser(), ["reconstruct", "s.h5", "-o", "m.ply"])
    assert config_from_args(args).poisson.server_memory is None  # the plan's 1 GB


def test_every_field_has_one_flag_and_the_flags_defaults_are_the_fields():
    """Each field declares its own flag (config.flag), and config.FIELDS, made from them, is
    the one table from flag to field: it covers every field of every section, names only
    flags reconstruct has, and the configuration the flags make by default is the
    dataclasses' own default (the parser takes its defaults from the fields)."""
    import dataclasses

    from mpirecon.cli.main import build_parser
    from mpirecon.cli.reconstruct import config_from_args
    from mpirecon.config import FIELDS, OWN_ARGUMENTS, WITHOUT_FLAGS, ReconstructionConfig

    parser = build_parser()
    flags = {o for a in parser.reconstruct_parser._actions for o in a.option_strings}
    assert set(FIELDS) <= flags
    config = ReconstructionConfig()
    paths = set()
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            paths |= {f"{field.name}.{f.name}" for f in dataclasses.fields(value)}
        else:
            paths.add(field.name)
    assert paths - set(WITHOUT_FLAGS) == set(FIELDS.values()) - set(OWN_ARGUMENTS.values())
    assert config_from_args(parser.parse_args(["reconstruct", "s.h5"])) == config.validate()
    given = config_from_args(parser.parse_args(["reconstruct", "s.h5", "--normals", "radius",
                                                "--normal-radius", "0.5", "--solver-slabs",
                                                "3", "--linear-fit", "--force"]))
    assert (given.normals.neighbourhood, given.normals.radius, given.poisson.slabs,
            given.poisson.linear_fit, given.force) == ("radius", 0.5, 3, True, True)
