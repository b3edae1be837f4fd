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
import sys

from .._version import __version__
from ..errors import ConfigError, MpireconError
from ..parallel.node import launched_ranks
from . import evaluate, info, ingest, merge, plan, preview, reconstruct, report
from .args import Parser
from .common import print_error, setup_logging


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="mpirecon", description="Distributed surface reconstruction of very "
                    "large point clouds with MPI.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug messages")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    parser.add_argument("--version", action="version", version=f"mpirecon {__version__}")
    # the same two flags after the command too (mpirecon reconstruct ... -q)
    common = Parser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="debug messages")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    ingest.add_parser(sub, common)
    info.add_parser(sub, common)
    parser.reconstruct_parser = reconstruct.add_parser(sub, common)  # --config fills it in
    plan.add_parser(sub, common)
    preview.add_parser(sub, common)
    report.add_parser(sub, common)
    merge.add_parser(sub, common)
    evaluate.add_parser(sub, common)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    size = launched_ranks()
    try:
        args = reconstruct.parse_with_config_file(build_parser(), argv)
    except ConfigError as exc:
        print_error(exc)
        return exc.exit_status
    if args.command == "reconstruct":
        return reconstruct.run(args)
    if args.command == "ingest":
        return ingest.run(args)
    if args.command == "merge":
        return merge.run(args)
    setup_logging(0, 1, args.verbose, args.quiet)
    try:
        if size > 1:
            raise ConfigError(f"'mpirecon {args.command}' runs in one process; it was "
                              f"started on {size} ranks")
        {"info": info.run, "plan": plan.run, "preview": preview.run, "report": report.run,
         "evaluate": evaluate.run}[args.command](args)
        return 0
    except MpireconError as exc:
        print_error(exc)
        return exc.exit_status
