"""``mpirecon ingest``: the point store from LAS/LAZ/PLY/XYZ/NPY files, on every rank of the
launch (one process is fine): see store/ingest.py."""

from __future__ import annotations

import logging

from .args import positive_int
from .common import on_every_rank, setup_logging
from .flags import add_store_options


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
                      crs=args.crs, vertical_datum=args.vertical_datum)
        logging.getLogger("mpirecon.store.ingest").info("rank %d: peak RSS %d MB", comm.Get_rank(),
                                                  peak_rss_bytes() // 2**20)
        if comm.Get_rank() == 0:
            print(f"wrote {args.output}: {meta.point_count} points, cell grid "
                  f"{meta.cell_shape[0]}x{meta.cell_shape[1]} of {meta.cell_size:.3g}, "
                  f"attributes: {', '.join(meta.attributes) or 'none'}")
        return 0

    return on_every_rank(comm, work)

