"""Writing one HDF5 file from all ranks so that it appears complete or not at all (the point
store and the HDF5 mesh share this).

The file is created under a temporary name, on every rank through MPI-IO when ``parallel``,
else on rank 0 only; ``create(fh)`` lays it out (collectively under MPI-IO), the ranks agree
that it worked, ``write(fh)`` fills it (``fh`` is None on ranks without the file; it may
communicate), the file is closed, the ranks agree again, ``finish(path)`` (if given) may read
the closed file on every rank and add to it (collective; it returns an error message or
None), and rank 0 renames it, or removes it on any error. Every rank then raises the same
OutputError, or none.
"""

from __future__ import annotations

import os

from ..atomic import temporary_name
from ..errors import MpireconError, OutputError
from .collective import first_error


def write_hdf5_atomically(comm, path: str, parallel: bool, create, write, what: str,
                          finish=None) -> None:
    """Collective. ``write`` returns an error message or None; exceptions of h5py and of
    mpirecon in either callback become the message, naming ``path`` and ``what``."""
    import h5py

    rank = comm.Get_rank()
    tmp = comm.bcast(temporary_name(path) if rank == 0 else None, root=0)

    def failed(exc) -> str:
        return str(exc) if isinstance(exc, MpireconError) else \
            f"{path}: cannot write the {what}: {exc}"

    error, fh = None, None
    try:
        if parallel:
            fh = h5py.File(tmp, "w", driver="mpio", comm=comm)
        elif rank == 0:
            fh = h5py.File(tmp, "w")
        if fh is not None:  # collective under MPI-IO: the same calls on every rank
            create(fh)
    except (OSError, ValueError) as exc:
        error = failed(exc)
    try:
        error = first_error(comm, error)
        if error is None:
            try:
                error = write(fh)
            except (MpireconError, OSError, ValueError) as exc:
                error = failed(exc)
    finally:
        if fh is not None:
            try:
                fh.close()  # collective under MPI-IO: every rank that opened gets here
            except (OSError, ValueError) as exc:
                error = error or failed(exc)
    error = first_error(comm, error)
    if error is None and finish is not None:
        try:
            error = finish(tmp)
        except (MpireconError, OSError, ValueError) as exc:
            error = failed(exc)
        error = first_error(comm, error)
    if rank == 0:
        if error is None:
            try:
                os.replace(tmp, path)
            except OSError as exc:
                error = failed(exc)
        if os.path.exists(tmp):
            os.remove(tmp)
    error = comm.bcast(error, root=0)
    if error is not None:
        raise OutputError(error)
