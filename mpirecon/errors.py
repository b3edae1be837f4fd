"""Exceptions that the command line turns into one-line messages and exit statuses."""

from __future__ import annotations


class MpireconError(Exception):
    """Base class: an error the user can act on (bad input, bad configuration)."""

    exit_status = 2

    def for_command_line(self) -> str:
        """The message as the command line says it (see ConfigError)."""
        return str(self)


class ConfigError(MpireconError, ValueError):
    """A parameter is out of range or inconsistent with another. Its message names the
    parameter as the Python API spells it (``normals.k``); ``flag_message``, where given, is
    the same sentence with the command line's flag (``--knn``), which the command line prints."""

    def __init__(self, message: str, flag_message: str | None = None):
        super().__init__(message)
        self.flag_message = flag_message

    def __reduce__(self):  # the flag message travels between ranks too
        return type(self), (str(self), self.flag_message)

    def for_command_line(self) -> str:
        return self.flag_message or str(self)


class InputError(MpireconError):
    """An input file is missing, unreadable or unsupported, or holds no usable point."""


class OutputError(MpireconError):
    """An output cannot be written: its directory is missing or not writable, the disk is full,
    a file of the same name is a directory. Nothing that looks complete is left."""


class StoreError(InputError):
    """Not a valid mpirecon point store (a missing dataset or attribute, a wrong version)."""


class ChunkError(MpireconError):
    """Processing a chunk failed; the message names the chunk."""

    exit_status = 3


class LowCoverageError(MpireconError):
    """The mesh was written but covers far less of the input than it should (coverage.py):
    marked incomplete, and the run does not say success."""

    exit_status = 5


class NothingDoneError(ChunkError):
    """Every chunk with points failed: no part of the mesh could be made."""

    exit_status = 4


class SolveFailed(ChunkError):
    """The distributed solve itself failed (its processes, its files), not the data: raised
    on every rank alike; --solver auto then solves the chunks one by one instead."""


class ChunkTimeout(ChunkError):
    """A chunk's surface took longer than --chunk-timeout (its child process was killed)."""


class ChildFailed(ChunkError):
    """The work raised in the child; carries the child's traceback text."""

    def __init__(self, message: str, traceback_text: str):
        super().__init__(message)
        self.traceback_text = traceback_text


class Terminated(BaseException):
    """The process was told to stop (SIGTERM from mpirun, the scheduler's time limit, scancel,
    bkill; or SIGINT). Not an Exception, so that no ``except Exception`` takes it for a failed
    chunk: it unwinds the whole run, and the ``finally`` blocks on the way remove the temporary
    files and stop the solver's processes. Exit status 128 + the signal's number."""

    def __init__(self, signum: int):
        import signal

        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.exit_status = 128 + signum
