"""Command line: the only place that names MPI.COMM_WORLD, installs logging handlers, sets
thread variables, and turns errors into exit statuses.

Exit statuses: 0 every chunk done; 3 partial (some chunks failed: the others are written and
the output is marked incomplete); 4 nothing done (every chunk with points failed); 5 the mesh
covers less of its input than --min-coverage (written, marked incomplete); 2 bad input or
configuration (the message says which file or flag), nothing written; 1 an unexpected internal
error (with a traceback).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from .config import MIN_COVERAGE
from .errors import ChunkError, ConfigError, LowCoverageError, MpireconError, NothingDoneError


def _positive_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _number_list(text: str) -> tuple[float, ...]:
    return tuple(_number(part) for part in text.split(",") if part.strip())


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 7,18, got {text!r}") from None


def _memory(text: str) -> float:
    from .plan import parse_memory

    try:
        return parse_memory(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _triple(text: str) -> tuple[float, float, float]:
    values = _number_list(text)
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got {text!r}")
    return values


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of exiting, so every rank reports through one path."""

    def error(self, message):
        raise ConfigError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mpirecon", description="Distributed surface reconstruction of very "
                     "large point clouds with MPI.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug messages")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    # the same two flags after the command too (mpirecon reconstruct ... -q)
    common = _Parser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS)
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    ing = sub.add_parser("ingest", parents=[common],
                         help="build a point store from LAS/LAZ/PLY/XYZ/NPY files")
    ing.add_argument("inputs", nargs="+", help="input point files")
    ing.add_argument("-o", "--output", required=True, help="store to write (HDF5)")
    ing.add_argument("--cell-size", type=_number, default=None,
                     help="x-y cell width of the store's index (default: extent / 512)")
    ing.add_argument("--batch", type=_positive_int, default=1_000_000,
                     help="points read at a time per rank: bounds memory (default 1000000)")
    ing.add_argument("--allow-mixed-crs", action="store_true",
                     help="ingest files whose coordinate systems differ (refused by default)")
    info = sub.add_parser("info", parents=[common], help="describe a point store")
    info.add_argument("store", help="point store (HDF5)")

    rec = sub.add_parser("reconstruct", parents=[common],
                         help="mesh a point store on all MPI ranks")
    rec.add_argument("store", help="point store made by 'mpirecon ingest'")
    rec.add_argument("-o", "--output", default=None,
                     help="mesh to write: .ply (binary, double-precision vertices) or .h5 "
                          "(HDF5, written in parallel)")
    rec.add_argument("--grid", default="1x1", help="chunks along x and y, NXxNY (default 1x1)")
    rec.add_argument("--split", default="uniform",
                     help="uniform: equal chunk widths (default); balanced: a k-d split, "
                          "columns at point-count quantiles of x, then each column's rows at "
                          "its own quantiles of y; cost: the same at quantiles of the "
                          "predicted time (both from the cell index)")
    rec.add_argument("--overlap", type=_number, default=0.05,
                     help="fraction of a chunk's width read beyond each side (default 0.05)")
    rec.add_argument("--method", default="poisson",
                     help="poisson (screened Poisson, default), bpa (ball pivoting) or alpha "
                          "(alpha shapes)")
    size = rec.add_mutually_exclusive_group()
    size.add_argument("--depth", type=_positive_int, default=None,
                      help="Poisson octree depth per chunk, 1..16 (default 9)")
    size.add_argument("--resolution", type=_number, default=None,
                      help="finest Poisson cell width in store units (overrides depth)")
    rec.add_argument("--samples-per-node", type=_number, default=1.5)
    rec.add_argument("--point-weight", type=_number, default=2.0)
    rec.add_argument("--full-depth", type=_positive_int, default=5)
    rec.add_argument("--scale", type=_number, default=1.1)
    rec.add_argument("--linear-fit", action="store_true")
    rec.add_argument("--solver", default="auto",
                     help="distributed: one Poisson solve over all chunks by PoissonRecon's "
                          "server (rank 0) and clients (the ranks), built by "
                          "scripts/build_poissonrecon.sh: seamless; open3d: Open3D's Poisson, "
                          "one solve per chunk; auto (default): distributed, unless the run "
                          "has --workdir or --chunks or the programs are missing, and open3d "
                          "if the distributed solve fails")
    rec.add_argument("--solver-slabs", type=_positive_int, default=None,
                     help="distributed solve: slabs along x, one client each, taken by the "
                          "ranks in turn (default: one per rank, at most 32); the mesh depends "
                          "on the slabs, not on the ranks: give it to get the same mesh from "
                          "any number of ranks")
    rec.add_argument("--solver-dir", default=None,
                     help="distributed solve: directory for its temporary files, seen by "
                          "every rank (default: the output's directory)")
    rec.add_argument("--trim-quantile", type=_number, default=0.02,
                     help="trim vertices below this quantile of Poisson density (default 0.02)")
    rec.add_argument("--support-radius", type=_number, default=None,
                     help="trim vertices farther than this (x-y) from any input point "
                          "(default: 4 x the store's x-y point spacing, at least 1.5 cells)")
    rec.add_argument("--knn", type=_positive_int, default=16,
                     help="neighbours for normal estimation (default 16)")
    rec.add_argument("--normals", default="knn", dest="neighbourhood",
                     help="neighbourhood for normals: knn (default), radius or hybrid "
                          "(radius, at most --knn neighbours)")
    rec.add_argument("--normal-radius", type=_number, default=None,
                     help="radius for --normals radius/hybrid")
    rec.add_argument("--orient", default="+z",
                     help="normal orientation: +z (aerial, default), sensor (towards "
                          "--sensor) or tangent (consistent tangent planes, closed objects)")
    rec.add_argument("--sensor", type=_triple, default=None, metavar="X,Y,Z",
                     help="sensor or camera position for --orient sensor")
    rec.add_argument("--ball-radius", type=_number_list, default=None, metavar="R[,R...]",
                     help="bpa: ball radii (default 1.5, 3 and 6 x the point spacing)")
    rec.add_argument("--clustering-radius", type=_number, default=0.0, metavar="PERCENT",
                     help="bpa: merge points closer than this percentage of the smallest "
                          "radius before pivoting (default 0: none)")
    rec.add_argument("--angle-threshold", type=_number, default=None, metavar="DEGREES",
                     help="bpa: reject triangles whose normal deviates more than this from "
                          "their neighbours' (default: none)")
    rec.add_argument("--fill-holes", type=_number, default=None, metavar="SIZE",
                     help="bpa: close holes whose border is shorter than SIZE")
    rec.add_argument("--alpha", type=_number, default=None,
                     help="alpha: the alpha radius (default 3 x the point spacing)")
    rec.add_argument("--reestimate-normals", action="store_true",
                     help="estimate normals even when the store carries them")
    rec.add_argument("--threads", type=_positive_int, default=None,
                     help="threads per rank (default: node cores / ranks on the node)")
    rec.add_argument("--merge", default="zip",
                     help="zip: clip chunks exactly at their boxes and stitch the seams "
                          "(default); crop: keep triangles by centroid and concatenate")
    rec.add_argument("--seam-tolerance", type=_number, default=None,
                     help="largest gap between two chunks' surfaces that the seam stitcher "
                          "closes (default: 4 finest cell widths)")
    rec.add_argument("--keep-classes", type=_int_list, default=None, metavar="C[,C...]",
                     help="use only points of these classes (e.g. 2,6: ground and buildings)")
    rec.add_argument("--drop-classes", type=_int_list, default=None, metavar="C[,C...]",
                     help="leave out points of these classes (e.g. 7,18: noise)")
    rec.add_argument("--bbox", type=_number_list, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
                     help="mesh only this x-y box of the store")
    rec.add_argument("--voxel", type=_number, default=None, metavar="SIZE",
                     help="decimate: one point per voxel of SIZE (quick previews)")
    rec.add_argument("--duplicate-tolerance", type=_number, default=None, metavar="D",
                     help="leave out points closer than D (3-D) to another point: exact and "
                          "near duplicates (default: a tenth of the point spacing; 0: keep "
                          "every point)")
    rec.add_argument("--weld-tolerance", type=_number, default=None,
                     help="seam vertices of two chunks at most this far apart become one "
                          "vertex (default: a tenth of the finest cell width; 0: no welding)")
    rec.add_argument("--tiles", default=None, metavar="DIR",
                     help="also write one PLY per chunk and an index tiles.json into DIR")
    rec.add_argument("--on-chunk-error", default="skip", choices=["skip", "fail"],
                     help="skip (default): a chunk that cannot be meshed is reported and left "
                          "out, the others are written (exit status 3, output marked "
                          "incomplete); fail: the whole run stops, nothing is written")
    rec.add_argument("--chunk-timeout", type=_number, default=None, metavar="SECONDS",
                     help="stop a chunk whose surface takes longer and report it failed "
                          "(it then runs in a child process; default: no limit)")
    rec.add_argument("--max-memory-per-rank", type=_memory, default=None, metavar="SIZE",
                     help="refuse, before reading any point, a plan predicted to need more per "
                          "rank (4GB, 512MiB; default: the node's memory / its ranks)")
    rec.add_argument("--force", action="store_true",
                     help="run even when the plan is predicted not to fit the memory")
    rec.add_argument("--min-coverage", type=_number, default=MIN_COVERAGE, metavar="FRACTION",
                     help="fail (exit status 5, output marked incomplete) when the mesh covers "
                          "less than this fraction of the input points (within 3 cells of a "
                          f"vertex; default {MIN_COVERAGE:g}; 0: never)")
    rec.add_argument("--report", default=None, help="write the JSON report here")
    rec.add_argument("--workdir", default=None, metavar="DIR",
                     help="keep every chunk's surface and status in DIR (for --resume, "
                          "--chunks and 'mpirecon merge'); chunk logs go to DIR/logs")
    rec.add_argument("--resume", action="store_true",
                     help="take the chunks already finished in --workdir with the same "
                          "configuration; redo failed and missing ones")
    rec.add_argument("--chunks", type=_int_list, default=None, metavar="ID[,ID...]",
                     help="process only these chunks (id = row x columns + column, from 0) "
                          "into --workdir, without -o: one job of a job array")
    rec.add_argument("--log-dir", default=None, metavar="DIR",
                     help="one log file per chunk in DIR (default with --workdir: its logs/)")
    rec.add_argument("--config", default=None, metavar="RUN.toml",
                     help="read flags from a TOML file: the same names as the flags (grid = "
                          "\"4x4\", depth = 10, ball-radius = [0.2, 0.4], ...); flags given "
                          "on the command line win")

    parser.reconstruct_parser = rec  # --config files fill in its defaults
    pla = sub.add_parser("plan", parents=[common],
                         help="predict per chunk its points, peak memory, triangles and time; "
                              "choose the grid for a memory per rank")
    pla.add_argument("store", help="point store (HDF5)")
    where = pla.add_mutually_exclusive_group()
    where.add_argument("--grid", default=None, help="chunks along x and y, NXxNY")
    where.add_argument("--max-memory-per-rank", type=_memory, default=None, metavar="SIZE",
                       help="choose the grid with the fewest chunks that fits SIZE per rank")
    cell = pla.add_mutually_exclusive_group()
    cell.add_argument("--depth", type=_positive_int, default=None)
    cell.add_argument("--resolution", type=_number, default=None)
    pla.add_argument("--overlap", type=_number, default=0.05)
    pla.add_argument("--split", default="uniform",
                     help="uniform (default), balanced or cost")
    pla.add_argument("--ranks", type=_positive_int, default=1,
                     help="ranks to plan for (default 1)")
    pla.add_argument("--with-workdir", action="store_true",
                     help="plan for a run with --workdir (finished chunks wait on disk, so a "
                          "rank needs its largest chunk's memory, not the sum)")
    pla.add_argument("--solver", default="auto", choices=("auto", "open3d", "distributed"),
                     help="the Poisson solver to plan for (default auto: distributed, or "
                          "open3d with --with-workdir, as reconstruct picks where "
                          "scripts/build_poissonrecon.sh has built the programs)")
    pla.add_argument("--solver-slabs", type=_positive_int, default=None,
                     help="the distributed solve's slabs (default: one per rank)")
    pla.add_argument("--json", default=None, help="also write the plan as JSON here")
    pla.add_argument("--plot", default=None, metavar="PNG",
                     help="draw the chunk grid over the point density, each chunk coloured by "
                          "its predicted cost and labelled with its rank")
    pre = sub.add_parser("preview", parents=[common],
                         help="a shaded picture of a mesh (decimated to render in seconds)")
    pre.add_argument("mesh", help="mesh (.ply or .h5)")
    pre.add_argument("-o", "--output", required=True, help="picture to write (.png)")
    pre.add_argument("--azimuth", type=_number, default=-60.0, help="degrees (default -60)")
    pre.add_argument("--elevation", type=_number, default=45.0, help="degrees (default 45)")
    pre.add_argument("--max-triangles", type=_positive_int, default=150_000,
                     help="decimate to about this many triangles (default 150000)")
    rep = sub.add_parser("report", parents=[common],
                         help="summarise a run's report; --plot draws its per-rank timeline")
    rep.add_argument("report", help="report JSON written by reconstruct/merge --report")
    rep.add_argument("--plot", default=None, metavar="PNG",
                     help="per-rank timeline of the chunks")
    mer = sub.add_parser("merge", parents=[common],
                         help="merge the chunks kept in a work directory into one mesh")
    mer.add_argument("workdir", help="work directory of runs with --workdir / --chunks")
    mer.add_argument("-o", "--output", required=True, help="mesh to write (.ply or .h5)")
    mer.add_argument("--report", default=None, help="write the JSON report here")
    mer.add_argument("--tiles", default=None, metavar="DIR",
                     help="also write one PLY per chunk and an index tiles.json into DIR")
    mer.add_argument("--threads", type=_positive_int, default=None,
                     help="threads per rank (default: node cores / ranks on the node)")
    mer.add_argument("--min-coverage", type=_number, default=None, metavar="FRACTION",
                     help="as reconstruct's (default: the run's own)")
    ev = sub.add_parser("evaluate", parents=[common],
                        help="distances from a store's points to a mesh, and edges")
    ev.add_argument("mesh", help="mesh (.ply or .h5)")
    ev.add_argument("store", help="point store the mesh was made from")
    ev.add_argument("--sample", type=_positive_int, default=200_000,
                    help="points sampled for distances (default 200000)")
    ev.add_argument("--grid", default=None,
                    help="also count open edges within 0.5 of this grid's interior seam lines")
    return parser


def parse_with_config_file(argv):
    """Parse the command line; a reconstruct --config file supplies defaults for its flags,
    so that what the command line says wins."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "command", None) != "reconstruct" or not args.config:
        return args
    import tomllib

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
        if action is None or dest in ("help", "config", "store", "output"):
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
                          "are reconstruct's flag names; store and output stay on the command "
                          "line)")
    rec.set_defaults(**defaults)
    return parser.parse_args(argv)


def config_from_args(args):
    from .config import (AlphaConfig, BallPivotingConfig, NormalsConfig, PointFilter,
                         PoissonConfig, ReconstructionConfig)
    from .grid import parse_grid

    return ReconstructionConfig(
        grid=parse_grid(args.grid), split=args.split, overlap=args.overlap, method=args.method,
        threads=args.threads, merge=args.merge, seam_tolerance=args.seam_tolerance,
        weld_tolerance=args.weld_tolerance, on_chunk_error=args.on_chunk_error,
        chunk_timeout=args.chunk_timeout, max_memory_per_rank=args.max_memory_per_rank,
        force=args.force, min_coverage=args.min_coverage,
        normals=NormalsConfig(k=args.knn, neighbourhood=args.neighbourhood,
                              radius=args.normal_radius, orient=args.orient,
                              sensor=args.sensor, reestimate=args.reestimate_normals),
        bpa=BallPivotingConfig(radii=args.ball_radius, clustering=args.clustering_radius,
                               angle_threshold=args.angle_threshold,
                               fill_holes=args.fill_holes),
        alpha=AlphaConfig(alpha=args.alpha),
        filters=PointFilter(keep_classes=args.keep_classes, drop_classes=args.drop_classes,
                            bbox=args.bbox, voxel=args.voxel,
                            duplicate_tolerance=args.duplicate_tolerance),
        poisson=PoissonConfig(depth=args.depth, resolution=args.resolution, scale=args.scale,
                              samples_per_node=args.samples_per_node,
                              point_weight=args.point_weight, full_depth=args.full_depth,
                              linear_fit=args.linear_fit, density_quantile=args.trim_quantile,
                              support_radius=args.support_radius, solver=args.solver,
                              slabs=args.solver_slabs),
    ).validate()


def launched_ranks() -> int:
    """World size as the launcher announces it, without initialising MPI."""
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        if var in os.environ:
            try:
                return int(os.environ[var])
            except ValueError:
                pass
    return 1


def _setup_logging(rank: int, size: int, verbose: bool, quiet: bool) -> None:
    level = logging.DEBUG if verbose else logging.INFO
    if quiet or rank != 0:
        level = logging.WARNING if not verbose else level
    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(level)
    handler.setFormatter(logging.Formatter(f"[{rank}/{size}] %(levelname)s %(name)s: "
                                           "%(message)s"))
    root = logging.getLogger("mpirecon")
    root.handlers[:] = [handler]
    # the terminal's level is on its handler: per-chunk log files take INFO on every rank
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    root.propagate = False


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    size = launched_ranks()
    try:
        args = parse_with_config_file(argv)
    except ConfigError as exc:
        _print_error(exc, rank_hint=os.environ.get("OMPI_COMM_WORLD_RANK", "0"))
        return exc.exit_status
    if args.command == "reconstruct":
        return _run_reconstruct(args)
    if args.command == "ingest":
        return _run_ingest(args)
    if args.command == "merge":
        return _run_merge(args)
    _setup_logging(0, 1, args.verbose, args.quiet)
    try:
        if size > 1:
            raise ConfigError(f"'mpirecon {args.command}' runs in one process; it was "
                              f"started on {size} ranks")
        if args.command == "info":
            from .info import print_info

            print_info(args.store)
        elif args.command == "plan":
            from .plan import plan_cli

            plan_cli(args)
        elif args.command == "preview":
            from .pictures import preview

            shown = preview(args.mesh, args.output, args.azimuth, args.elevation,
                            args.max_triangles)
            print(f"wrote {args.output}: {shown['shown']} of {shown['triangles']} triangles "
                  "shown")
        elif args.command == "report":
            from .report import report_cli

            report_cli(args.report, args.plot)
        elif args.command == "evaluate":
            from .quality import evaluate_cli

            evaluate_cli(args.mesh, args.store, args.sample, args.grid)
        return 0
    except MpireconError as exc:
        _print_error(exc)
        return exc.exit_status


def _run_ingest(args) -> int:
    """On every rank of the launch (one process is fine): see ingest.py."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    _setup_logging(comm.Get_rank(), comm.Get_size(), args.verbose, args.quiet)
    from .report import peak_rss_bytes
    from .store import ingest

    def work() -> int:
        meta = ingest(args.inputs, args.output, cell_size=args.cell_size, comm=comm,
                      batch=args.batch, allow_mixed_crs=args.allow_mixed_crs)
        logging.getLogger("mpirecon.ingest").info("rank %d: peak RSS %d MB", comm.Get_rank(),
                                                  peak_rss_bytes() // 2**20)
        if comm.Get_rank() == 0:
            print(f"wrote {args.output}: {meta.point_count} points, cell grid "
                  f"{meta.cell_shape[0]}x{meta.cell_shape[1]} of {meta.cell_size:.3g}, "
                  f"attributes: {', '.join(meta.attributes) or 'none'}")
        return 0

    return _on_every_rank(comm, work)


def _on_every_rank(comm, work) -> int:
    """Run a collective command; its exit status. Errors are agreed on by the command itself
    (the same MpireconError on every rank); anything else is a bug, where ranks may disagree,
    so only Abort is safe from hanging."""
    try:
        return work()
    except MpireconError as exc:
        _print_error(exc, rank_hint=comm.Get_rank())
        return exc.exit_status
    except Exception:  # noqa: BLE001
        logging.getLogger("mpirecon").exception("internal error")
        comm.Abort(1)
        return 1


def _print_error(exc: BaseException, rank_hint="0") -> None:
    if str(rank_hint) == "0":
        print(f"mpirecon: error: {exc}", file=sys.stderr)


def _run_reconstruct(args) -> int:
    try:
        config = config_from_args(args)
    except MpireconError as exc:  # same arguments on every rank: all fail here, no MPI yet
        _print_error(exc, rank_hint=os.environ.get("OMPI_COMM_WORLD_RANK", "0"))
        return exc.exit_status
    _set_openmp_threads(config.threads)

    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    _setup_logging(comm.Get_rank(), comm.Get_size(), args.verbose, args.quiet)
    from .pipeline import reconstruct

    def work() -> int:
        report = reconstruct(args.store, args.output, config, comm, report_path=args.report,
                             tiles=args.tiles, workdir=args.workdir, resume=args.resume,
                             chunks=args.chunks, log_dir=args.log_dir,
                             solver_dir=args.solver_dir)
        _raise_if_chunks_failed(report, args.output, args.workdir)
        _raise_if_coverage_too_low(report, args.output)
        return 0

    return _on_every_rank(comm, work)


def _set_openmp_threads(threads: int | None) -> None:
    """OpenMP's thread count, before Open3D is first imported: the rank's threads, or the cores
    shared by the ranks launched here; the user's OMP_NUM_THREADS wins."""
    default = threads or max(1, (os.cpu_count() or 1) // launched_ranks())
    os.environ.setdefault("OMP_NUM_THREADS", str(default))


def _run_merge(args) -> int:
    _set_openmp_threads(args.threads)
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    _setup_logging(comm.Get_rank(), comm.Get_size(), args.verbose, args.quiet)
    from .pipeline import merge

    def work() -> int:
        report = merge(args.workdir, args.output, comm, report_path=args.report,
                       tiles=args.tiles, threads=args.threads, min_coverage=args.min_coverage)
        _raise_if_chunks_failed(report, args.output, args.workdir, merging=True)
        _raise_if_coverage_too_low(report, args.output)
        return 0

    return _on_every_rank(comm, work)


def _raise_if_chunks_failed(report: dict, output, workdir, merging=False) -> None:
    failed = [c for c in report["chunks"] if c["status"] == "failed"]
    if not failed:
        return
    what = (f"{output} holds the others and is marked incomplete (PLY comment / HDF5 "
            "attribute failed_chunks)" if output else f"the others are kept in {workdir}")
    ids = " ".join(str(c["id"]) for c in failed)
    hint = f"; rerun them with --workdir {workdir} --resume" if workdir else ""
    if merging:
        hint = (f"; process them into {workdir} ('mpirecon reconstruct STORE --chunks "
                f"{ids.replace(' ', ',')} --workdir {workdir}') and merge again")
    nothing = all(c["status"] != "done" for c in report["chunks"])
    error = NothingDoneError if nothing else ChunkError
    raise error(f"{len(failed)} of {len(report['chunks'])} chunks could not be meshed "
                f"(chunks {ids}; chunk {failed[0]['id']}: {failed[0]['message']}); "
                f"{what}{hint}")


def _raise_if_coverage_too_low(report: dict, output) -> None:
    coverage = report.get("coverage") or {}
    if not coverage.get("too_low"):
        return
    raise LowCoverageError(
        f"the mesh covers only {100 * coverage['fraction']:.1f}% of the input points (fewer "
        f"than --min-coverage {coverage['min_coverage']:g}): {output} is written but marked "
        "incomplete; see the log and the report's chunks (coverage) for where the surface was "
        "lost, and give --min-coverage 0 if this is expected")
