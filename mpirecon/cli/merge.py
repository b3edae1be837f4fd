"""``mpirecon merge``: the chunks kept in a work directory merged into one mesh."""

from __future__ import annotations

from .args import number
from .common import (
    on_every_rank,
    raise_if_chunks_failed,
    raise_if_coverage_too_low,
    set_openmp_threads,
    setup_logging,
)
from .flags import add_config_flags, add_extra_outputs, add_vertical_datum


def add_parser(sub, common) -> None:
    """The ``merge`` subcommand and its flags."""
    mer = sub.add_parser("merge", parents=[common],
                         help="merge the chunks kept in a work directory into one mesh")
    mer.add_argument("workdir", help="work directory of runs with --workdir / --chunks")
    mer.add_argument("-o", "--output", required=True,
                     help="mesh to write (.ply, .h5, .glb or .obj)")
    add_extra_outputs(mer)
    add_vertical_datum(mer)
    add_config_flags(mer, ("--threads",))
    mer.add_argument("--min-coverage", type=number, default=None, metavar="FRACTION",
                     help="as reconstruct's (default: the run's own)")

def run(args) -> int:
    set_openmp_threads(args.threads)
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    setup_logging(comm.Get_rank(), comm.Get_size(), args.verbose, args.quiet)
    from ..run.pipeline import merge

    def work() -> int:
        report = merge(args.workdir, args.output, comm, report_path=args.report,
                       tiles=args.tiles, threads=args.threads, min_coverage=args.min_coverage,
                       origin=args.origin, float32=args.float32, tiles3d=args.tiles3d,
                       vertical_datum=args.vertical_datum)
        raise_if_chunks_failed(report, args.output, args.workdir, merging=True)
        raise_if_coverage_too_low(report, args.output)
        return 0

    return on_every_rank(comm, work)

