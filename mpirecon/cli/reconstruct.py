"""``mpirecon reconstruct``: the store meshed on every rank (or point files, ingested first
into a store that later runs reuse); its flags (grouped as in the README), a --config file's
defaults for them, the configuration they make, and the exit statuses of a run that failed in
part."""

from __future__ import annotations

import argparse
import os

from ..config import MIN_COVERAGE, refusal
from ..errors import ConfigError, MpireconError
from .args import (
    int_list,
    memory,
    number,
    number_list,
    positive_int,
    triple,
    word_list,
)
from .common import (
    on_every_rank,
    print_error,
    raise_if_chunks_failed,
    raise_if_coverage_too_low,
    set_openmp_threads,
    setup_logging,
)
from .flags import (
    add_depth_or_resolution,
    add_extra_outputs,
    add_solver,
    add_solver_sizing,
    add_split_and_overlap,
    add_store_options,
    add_threads,
)


def add_parser(sub, common):
    """The ``reconstruct`` subcommand and its flags, in the groups the README lists."""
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
    grid = rec.add_argument_group("chunks")
    grid.add_argument("--grid", default="1x1", help="chunks along x and y, NXxNY (default 1x1)")
    add_split_and_overlap(grid)
    grid.add_argument("--method", default="poisson",
                      help="poisson (screened Poisson, default), bpa (ball pivoting) or alpha "
                           "(alpha shapes)")
    add_threads(grid)
    poi = rec.add_argument_group("poisson")
    add_depth_or_resolution(poi)
    poi.add_argument("--samples-per-node", type=number, default=1.5,
                     help="fewest points in an octree node before it is refined no more "
                          "(default 1.5; more smooths noisy data)")
    poi.add_argument("--point-weight", type=number, default=2.0,
                     help="screening: how strongly the surface is held to the points "
                          "(default 2; 0 is unscreened Poisson)")
    poi.add_argument("--full-depth", type=positive_int, default=5,
                     help="depth to which the octree is complete everywhere (default 5)")
    poi.add_argument("--scale", type=number, default=1.1,
                     help="the Poisson cube is this many times the extent it covers (default "
                          "1.1: a 5%% margin on each side, at least 8 cells)")
    poi.add_argument("--linear-fit", action="store_true",
                     help="place the iso-surface's vertices by linear fit of the implicit "
                          "function (sharper, noisier)")
    poi.add_argument("--trim-quantile", type=number, default=0.02,
                     help="trim vertices below this quantile of Poisson density (default 0.02)")
    poi.add_argument("--support-radius", type=number, default=None,
                     help="trim vertices farther than this (x-y) from any input point "
                          "(default: 4 x the store's x-y point spacing, at least 1.5 cells)")
    add_solver(poi)
    add_solver_sizing(poi)
    poi.add_argument("--solver-dir", default=None,
                     help="distributed solve: directory for its temporary files, seen by "
                          "every rank (default: the output's directory)")
    poi.add_argument("--solve-timeout", type=number, default=None, metavar="SECONDS",
                     help="distributed solve: stop it (and fail, or with --solver auto fall "
                          "back to chunk-by-chunk solves) when it takes longer (default: no "
                          "limit)")
    bpa = rec.add_argument_group("ball pivoting (--method bpa) and alpha shapes (--method "
                                 "alpha)")
    bpa.add_argument("--ball-radius", type=number_list, default=None, metavar="R[,R...]",
                     help="bpa: ball radii (default 1.5, 3 and 6 x the point spacing)")
    bpa.add_argument("--clustering-radius", type=number, default=0.0, metavar="PERCENT",
                     help="bpa: merge points closer than this percentage of the smallest "
                          "radius before pivoting (default 0: none)")
    bpa.add_argument("--angle-threshold", type=number, default=None, metavar="DEGREES",
                     help="bpa: reject triangles whose normal deviates more than this from "
                          "their neighbours' (default: none)")
    bpa.add_argument("--fill-holes", type=number, default=None, metavar="SIZE",
                     help="bpa: close holes whose border is shorter than SIZE")
    bpa.add_argument("--alpha", type=number, default=None,
                     help="alpha: the alpha radius (default 3 x the point spacing)")
    nor = rec.add_argument_group("normals")
    nor.add_argument("--knn", type=positive_int, default=16,
                     help="neighbours for normal estimation (default 16)")
    nor.add_argument("--normals", default="knn",
                     help="neighbourhood for normals: knn (default), radius or hybrid "
                          "(radius, at most --knn neighbours)")
    nor.add_argument("--normal-radius", type=number, default=None,
                     help="radius for --normals radius/hybrid")
    nor.add_argument("--orient", default="+z",
                     help="normal orientation: +z (aerial, default), sensor (towards "
                          "--sensor) or tangent (consistent tangent planes, closed objects)")
    nor.add_argument("--sensor", type=triple, default=None, metavar="X,Y,Z",
                     help="sensor or camera position for --orient sensor")
    nor.add_argument("--reestimate-normals", action="store_true",
                     help="estimate normals even when the store carries them")
    sea = rec.add_argument_group("seams")
    sea.add_argument("--merge", default="zip",
                     help="zip: clip chunks exactly at their boxes and stitch the seams "
                          "(default); crop: keep triangles by centroid and concatenate")
    sea.add_argument("--seam-tolerance", type=number, default=None,
                     help="largest gap between two chunks' surfaces that the seam stitcher "
                          "closes (default: 4 finest cell widths)")
    sea.add_argument("--weld-tolerance", type=number, default=None,
                     help="seam vertices of two chunks at most this far apart become one "
                          "vertex (default: a tenth of the finest cell width; 0: no welding)")
    pts = rec.add_argument_group("points")
    pts.add_argument("--keep-classes", type=int_list, default=None, metavar="C[,C...]",
                     help="use only points of these classes (e.g. 2,6: ground and buildings)")
    pts.add_argument("--drop-classes", type=int_list, default=None, metavar="C[,C...]",
                     help="leave out points of these classes (e.g. 7,18: noise)")
    pts.add_argument("--returns", type=word_list, default=None, metavar="R[,R...]",
                     help="use only these returns of each pulse: first, last (of several), "
                          "intermediate, only (single returns); e.g. last,only for the ground "
                          "under trees, first,only for the canopy and roofs")
    pts.add_argument("--bbox", type=number_list, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
                     help="mesh only this x-y box of the store")
    pts.add_argument("--voxel", type=number, default=None, metavar="SIZE",
                     help="decimate: one point per voxel of SIZE (quick previews)")
    pts.add_argument("--duplicate-tolerance", type=number, default=None, metavar="D",
                     help="leave out points closer than D (3-D) to another point: exact and "
                          "near duplicates (default: a tenth of the point spacing; 0: keep "
                          "every point)")
    pts.add_argument("--keep-z-outliers", action="store_true",
                     help="keep the points that ingest found isolated far above or below "
                          "every surface (birds, multipath; 'mpirecon info' counts them): "
                          "the lattice then spans them too, and its cells grow with it")
    run = rec.add_argument_group("runs")
    run.add_argument("--on-chunk-error", default="skip", choices=["skip", "fail"],
                     help="skip (default): a chunk that cannot be meshed is reported and left "
                          "out, the others are written (exit status 3, output marked "
                          "incomplete); fail: the whole run stops, nothing is written")
    run.add_argument("--chunk-timeout", type=number, default=None, metavar="SECONDS",
                     help="stop a chunk whose surface takes longer and report it failed "
                          "(it then runs in a child process; default: no limit)")
    run.add_argument("--max-memory-per-rank", type=memory, default=None, metavar="SIZE",
                     help="refuse, before reading any point, a plan predicted to need more per "
                          "rank (4GB, 512MiB; default: the node's memory / its ranks)")
    run.add_argument("--force", action="store_true",
                     help="run even when the plan is predicted not to fit the memory")
    run.add_argument("--min-coverage", type=number, default=MIN_COVERAGE, metavar="FRACTION",
                     help="fail (exit status 5, output marked incomplete) when the mesh covers "
                          "less than this fraction of the input points (within 3 cells of a "
                          f"vertex; default {MIN_COVERAGE:g}; 0: never)")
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
        FIELDS,
        OWN_ARGUMENTS,
        AlphaConfig,
        BallPivotingConfig,
        NormalsConfig,
        PointFilter,
        PoissonConfig,
        ReconstructionConfig,
    )
    from ..geometry.grid import parse_grid

    sections: dict[str, dict] = {"": {}}
    for flag, field in FIELDS.items():
        if field in OWN_ARGUMENTS:
            continue
        value = getattr(args, flag[2:].replace("-", "_"))
        head, _, name = field.rpartition(".")
        sections.setdefault(head, {})[name] = parse_grid(value) if field == "grid" else value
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
                             float32=args.float32, tiles3d=args.tiles3d, store_ready=ready)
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
                             threads=config.threads, may_ingest=args.chunks is None)
    return ready.path, ready
