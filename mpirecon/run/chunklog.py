"""Per-chunk log files: while a rank processes a chunk, what mpirecon logs also goes to that
chunk's own file (the seed's "each chunk has its own log"), tracebacks included."""

from __future__ import annotations

import logging
import os
import socket
from contextlib import contextmanager

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def chunk_log_path(log_dir: str, chunk_id: int) -> str:
    return os.path.join(log_dir, f"chunk_{chunk_id:06d}.log")


@contextmanager
def chunk_log(log_dir: str | None, chunk_id: int, rank: int):
    """Within the block, mpirecon's messages are appended to ``log_dir``/chunk_ID.log (a
    resumed chunk's log keeps the attempts before). A no-op without ``log_dir``.

    The file handler takes INFO and above; whether INFO reaches it depends on the "mpirecon"
    logger's level, which the command line sets to INFO (the embedding caller chooses)."""
    if log_dir is None:
        yield
        return
    handler = logging.FileHandler(chunk_log_path(log_dir, chunk_id), mode="a")
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter(FORMAT))
    logger = logging.getLogger("mpirecon")
    logger.addHandler(handler)
    try:  # a header for the file alone: the terminal need not hear of every chunk's start
        handler.handle(logging.makeLogRecord({
            "name": "mpirecon.chunklog", "levelno": logging.INFO, "levelname": "INFO",
            "msg": "chunk %d on rank %d of %s (pid %d)",
            "args": (chunk_id, rank, socket.gethostname(), os.getpid())}))
        yield
    finally:
        logger.removeHandler(handler)
        handler.close()
