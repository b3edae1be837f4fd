"""What the commands share at run time: logging handlers with the rank in every line, errors
turned into one message and an exit status (printed once, by the first rank), and the OpenMP
thread count set before Open3D loads."""

from __future__ import annotations

import logging
import os
import sys

from ..errors import ChunkError, LowCoverageError, MpireconError, NothingDoneError, Terminated
from ..parallel import stopping
from ..parallel.node import launched_rank, launched_ranks_on_this_node, threads_per_rank


def setup_logging(rank: int, size: int, verbose: bool, quiet: bool) -> None:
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


def on_every_rank(comm, work) -> int:
    """Run a collective command; its exit status. Errors are agreed on by the command itself
    (the same MpireconError on every rank); anything else is a bug, where ranks may disagree,
    so only Abort is safe from hanging. Told to stop (Terminated), each rank says so and ends
    at once, without MPI's finalize (the other ranks may be gone or in a collective)."""
    try:
        stopping.install()  # SIGTERM and SIGINT unwind the run through its cleanups
        return work()
    except Terminated as exc:
        logging.getLogger("mpirecon").error("rank %d: %s; temporary files removed, nothing "
                                            "written that looks complete", comm.Get_rank(), exc)
        sys.stderr.flush()
        os._exit(exc.exit_status)
    except MpireconError as exc:
        print_error(exc, rank=comm.Get_rank())
        return exc.exit_status
    except Exception:  # noqa: BLE001
        logging.getLogger("mpirecon").exception("internal error")
        comm.Abort(1)
        return 1


def print_error(exc: BaseException, rank: int | None = None) -> None:
    """The one-line error, naming the command line's flags, printed by rank 0 only (every rank
    has the same one); before MPI starts the launcher's variables say which rank this is
    (Open MPI, MPICH, PMIx, Slurm)."""
    if (launched_rank() if rank is None else rank) == 0:
        text = exc.for_command_line() if isinstance(exc, MpireconError) else str(exc)
        print(f"mpirecon: error: {text}", file=sys.stderr)


def set_openmp_threads(threads: int | None) -> None:
    """OpenMP's thread count, before Open3D is first imported: the rank's threads by the one
    rule the pipeline uses too (parallel.node.threads_per_rank), with the ranks the launcher
    put on this node; the user's OMP_NUM_THREADS wins."""
    default = threads_per_rank(threads, launched_ranks_on_this_node())
    os.environ.setdefault("OMP_NUM_THREADS", str(default))


def raise_if_chunks_failed(report: dict, output, workdir, merging=False) -> None:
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


def raise_if_coverage_too_low(report: dict, output) -> None:
    coverage = report.get("coverage") or {}
    if not coverage.get("too_low"):
        return
    from ..run.write import coverage_words

    raise LowCoverageError(
        f"{coverage_words(coverage)}: {output} is written but marked "
        "incomplete; see the log and the report's chunks (coverage) for where the surface was "
        "lost, and give --min-coverage 0 if this is expected")
