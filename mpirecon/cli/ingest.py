"""``mpirecon ingest``: the point store from LAS/LAZ/PLY/XYZ/NPY files, on every rank of the
launch (one process is fine): see store/ingest.py."""

from __future__ import annotations

import logging

from .args import number, positive_int
from .common import on_every_rank, setup_logging


def add_parser(sub, common) -> None:
    """The ``ingest`` subcommand and its flags."""
    ing = sub.add_parser("ingest", parents=[common],
                         help="build a point store from LAS/LAZ/PLY/XYZ/NPY files")
    ing.add_argument("inputs", nargs="+",
                     help="input point files, or directories of them (searched to any depth)")
    ing.add_argument("-o", "--output", required=True, help="store to write (HDF5)")
    add_store_options(ing)
    ing.add_argument("--threads", type=positive_int, default=None,
                     help="LAZ decoding threads per rank (default: the node's cores divided "
                          "among its ranks)")


def add_store_options(group) -> None:
    """The flags that shape a store, for ``ingest`` and for ``reconstruct`` given point files."""
    group.add_argument("--cell-size", type=number, default=None,
                       help="x-y cell width of the store's index (default: extent / 512)")
    group.add_argument("--batch", type=positive_int, default=1_000_000,
                       help="points read at a time per rank: bounds memory (default 1000000)")
    group.add_argument("--crs", default=None, metavar="EPSG:N|WKT",
                       help="the coordinate system of inputs that record none (XYZ, NPY, LAS "
                            "without one); inputs that record another are refused")
    group.add_argument("--allow-mixed-crs", action="store_true",
                       help="ingest files whose coordinate systems differ (refused by "
                            "default)")
    group.add_argument("--allow-scattered", action="store_true",
                       help="ingest files that lie so far apart that one is likely in other "
                            "units or another coordinate system (refused by default)")

def run(args) -> int:
    """On every rank of the launch (one process is fine): see store/ingest.py."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    setup_logging(comm.Get_rank(), comm.Get_size(), args.verbose, args.quiet)
    from ..parallel.node import peak_rss_bytes
    from ..store.ingest import ingest

    def work() -> int:
        meta = ingest(args.inputs, args.output, cell_size=args.cell_size, comm=comm,
                      batch=args.batch, allow_mixed_crs=args.allow_mixed_crs,
                      allow_scattered=args.allow_scattered, threads=args.threads,
                      crs=args.crs)
        logging.getLogger("mpirecon.store.ingest").info("rank %d: peak RSS %d MB", comm.Get_rank(),
                                                  peak_rss_bytes() // 2**20)
        if comm.Get_rank() == 0:
            print(f"wrote {args.output}: {meta.point_count} points, cell grid "
                  f"{meta.cell_shape[0]}x{meta.cell_shape[1]} of {meta.cell_size:.3g}, "
                  f"attributes: {', '.join(meta.attributes) or 'none'}")
        return 0

    return on_every_rank(comm, work)

