"""Exceptions that the command line turns into one-line messages and exit statuses."""


class MpireconError(Exception):
    """Base class: an error the user can act on (bad input, bad configuration)."""

    exit_status = 2


class ConfigError(MpireconError, ValueError):
    """A parameter is out of range or inconsistent with another."""


class InputError(MpireconError):
    """An input file is missing, unreadable, of an unsupported format or holds no usable points."""


class StoreError(InputError):
    """A point store is not a valid mpirecon store (missing dataset, attribute, or wrong version)."""


class ChunkError(MpireconError):
    """Processing a chunk failed; the message names the chunk."""

    exit_status = 3
