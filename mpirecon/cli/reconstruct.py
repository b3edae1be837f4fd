"""``mpirecon reconstruct``: the store meshed on every rank (or point files, ingested first
into a store that later runs reuse); its flags (grouped as in the README), a --config file's
defaults for them, the configuration they make, and the exit statuses of a run that failed in
part."""

from __future__ import annotations

import argparse
import os

from ..config import refusal
from ..errors import ConfigError, MpireconError
from .args import int_list
from .common import (
    on_every_rank,
    print_error,
    raise_if_chunks_failed,
    raise_if_coverage_too_low,
    set_openmp_threads,
    setup_logging,
)
from .flags import add_config_flags, add_extra_outputs, add_store_options


def add_parser(sub, common):
    """The ``reconstruct`` subcommand: its inputs and outputs, then the configuration's flags
    in the groups the README lists (made from the fields' metadata: cli/flags.py), and the
    flags of the run itself."""
    rec = sub.add_parser("reconstruct", parents=[common],
                         help="mesh a point store, or point files, on all MPI ranks")
    rec.add_argument("inputs", nargs="+", metavar="STORE|POINTS",
                     help="a point store made by 'mpirecon ingest', or LAS/LAZ/PLY/XYZ/NPY "
                          "files and directories of them: ingested first by the same ranks "
                          "into --store, which the next run with the same files reuses")
    ing = rec.add_argument_group("point files (ingested before the run)")
    ing.add_argument("--store", default=None, metavar="STORE.h5",
                     help="where the point files' store goes (default: beside the output, "
                          "MESH.store.h5); reused while the files are unchanged")
    add_store_options(ing)
    out = rec.add_argument_group("outputs")
    out.add_argument("-o", "--output", default=None,
                     help="mesh to write: .ply (binary, double-precision vertices), .h5 "
                          "(HDF5, written in parallel, with an XDMF sidecar), .glb (binary "
                          "glTF, float32 less an origin) or .obj (text)")
    add_extra_outputs(out)
    groups = add_config_flags(rec)
    groups["poisson"].add_argument(
        "--solver-dir", default=None,
        help="distributed solve: directory for its temporary files, seen by every rank "
             "(default: the output's directory)")
    run = groups["runs"]
    run.add_argument("--workdir", default=None, metavar="DIR",
                     help="keep every chunk's surface and status in DIR (for --resume, "
                          "--chunks and 'mpirecon merge'); chunk logs go to DIR/logs")
    run.add_argument("--resume", action="store_true",
                     help="take the chunks already finished in --workdir with the same "
                          "configuration; redo failed and missing ones")
    run.add_argument("--chunks", type=int_list, default=None, metavar="ID[,ID...]",
                     help="process only these chunks (id = row x columns + column, from 0) "
                          "into --workdir, without -o: one job of a job array")
    run.add_argument("--log-dir", default=None, metavar="DIR",
                     help="one log file per chunk in DIR (default with --workdir: its logs/)")
    run.add_argument("--config", default=None, metavar="RUN.toml",
                     help="read flags from a TOML file: the same names as the flags (grid = "
                          "\"4x4\", depth = 10, ball-radius = [0.2, 0.4], ...); flags given "
                          "on the command line win")
    return rec


def toml_reader():
    """The standard library's TOML reader (Python 3.11 on), else tomli, its backport (a
    dependency on older Pythons, pyproject.toml): the same load() and TOMLDecodeError."""
    try:
        import tomllib
    except ImportError:
        try:
            import tomli as tomllib
        except ImportError:
            raise ConfigError("--config needs a TOML reader: Python 3.11 or later, or "
                              "'pip install tomli'") from None
    return tomllib


def parse_with_config_file(parser, argv):
    """Parse the command line with ``parser`` (cli.main.build_parser's); a reconstruct --config
    file supplies defaults for its flags, so that what the command line says wins."""
    args = parser.parse_args(argv)
    if getattr(args, "command", None) != "reconstruct" or not args.config:
        return args
    tomllib = toml_reader()
    try:
        with open(args.config, "rb") as fh:
            values = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{args.config}: cannot read the configuration file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{args.config}: not valid TOML: {exc}") from None
    rec = parser.reconstruct_parser
    by_dest = {a.dest: a for a in rec._actions}
    defaults, unknown = {}, []
    for key, value in values.items():
        dest = key.replace("-", "_")
        action = by_dest.get(dest)
        if action is None or dest in ("help", "config", "inputs", "store", "output"):
            unknown.append(key)
            continue
        if isinstance(value, list):
            value = tuple(value)
        elif action.type is not None and not isinstance(value, bool):
            try:  # the flag's own parsing: "4x4", numbers, lists given as strings
                value = action.type(str(value)) if not isinstance(value, (int, float)) \
                    else value
            except argparse.ArgumentTypeError as exc:
                raise ConfigError(f"{args.config}: {key}: {exc}") from None
        defaults[dest] = value
    # --depth and --resolution exclude each other: the one on the command line wins
    for given, other in (("depth", "resolution"), ("resolution", "depth")):
        if getattr(args, given) is not None:
            defaults.pop(other, None)
    if unknown:
        raise ConfigError(f"{args.config}: unknown keys {', '.join(sorted(unknown))} (the keys "
                          "are reconstruct's flag names; the inputs, --store and the output "
                          "stay on the command line)")
    rec.set_defaults(**defaults)
    return parser.parse_args(argv)


def config_from_args(args):
    """The configuration the flags say, field by field as config.FIELDS maps them (a flag's
    dest is its name: --solver-slabs sets args.solver_slabs)."""
    from ..config import (
        AlphaConfig,
        BallPivotingConfig,
        NormalsConfig,
        PointFilter,
        PoissonConfig,
        ReconstructionConfig,
        config_flags,
    )

    sections: dict[str, dict] = {"": {}}
    for flag, (field, _) in config_flags().items():
        head, _, name = field.rpartition(".")
        sections.setdefault(head, {})[name] = getattr(args, flag[2:].replace("-", "_"))
    parts = {"normals": NormalsConfig, "bpa": BallPivotingConfig, "alpha": AlphaConfig,
             "filters": PointFilter, "poisson": PoissonConfig}
    return ReconstructionConfig(**sections.pop(""), **{
        head: parts[head](**values) for head, values in sections.items()}).validate()


def run(args) -> int:
    try:
        config = config_from_args(args)
    except MpireconError as exc:  # same arguments on every rank: all fail here, no MPI yet
        print_error(exc)
        return exc.exit_status
    set_openmp_threads(config.threads)

    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    setup_logging(comm.Get_rank(), comm.Get_size(), args.verbose, args.quiet)
    from ..run.pipeline import reconstruct

    def work() -> int:
        store, ready = store_to_read(args, config, comm)
        report = reconstruct(store, args.output, config, comm, report_path=args.report,
                             tiles=args.tiles, workdir=args.workdir, resume=args.resume,
                             chunks=args.chunks, log_dir=args.log_dir,
                             solver_dir=args.solver_dir, origin=args.origin,
                             float32=args.float32, tiles3d=args.tiles3d, store_ready=ready,
                             vertical_datum=args.vertical_datum)
        raise_if_chunks_failed(report, args.output, args.workdir)
        raise_if_coverage_too_low(report, args.output)
        return 0

    return on_every_rank(comm, work)


def store_to_read(args, config, comm):
    """Collective: the store the run reads, and how it came to be (None: given as a store).
    Point files go into --store (default MESH.store.h5 beside the output), once the run's
    flags are known to go together, by the run's own ranks; reused while they are unchanged."""
    from ..output.outputs import Outputs
    from ..run.pipeline import check_request
    from ..store.reuse import is_point_store, store_for_inputs

    inputs = args.inputs
    if len(inputs) == 1 and is_point_store(inputs[0]):
        if args.store:
            raise refusal(f"--store is where point files are ingested; {inputs[0]} is a "
                          "store already")
        return inputs[0], None
    check_request(config, Outputs(args.output, args.report, args.tiles, args.tiles3d,
                                  args.origin, args.float32),
                  workdir=args.workdir, resume=args.resume, chunks=args.chunks)
    if args.chunks is not None and not args.store:
        raise refusal("--chunks jobs share one store: name it with --store (made first by "
                      "'mpirecon ingest', or by one run without --chunks; the jobs never "
                      "ingest)")
    store = args.store or os.path.splitext(args.output)[0] + ".store.h5"
    ready = store_for_inputs(inputs, store, comm, cell_size=args.cell_size, crs=args.crs,
                             allow_mixed_crs=args.allow_mixed_crs,
                             allow_scattered=args.allow_scattered, batch=args.batch,
                             threads=config.threads, may_ingest=args.chunks is None,
                             vertical_datum=args.vertical_datum)
    return ready.path, ready
