"""The store for a list of point files, as ``reconstruct TILES... -o MESH`` needs it: the one
already there when ingest made it from exactly these files (the same paths in the same order,
each with the size and modification time it had then) with the same options, else a new one
ingested with the run's own ranks. A store made before ingest recorded sizes and times, or
from other files, is ingested again; a file there that is not a point store is never
overwritten.

``store_for_inputs`` is collective; the rest is pure or reads files on one process.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass

from ..errors import InputError, MpireconError

log = logging.getLogger(__name__)


def options_record(cell_size, crs, allow_mixed_crs: bool, allow_scattered: bool) -> str:
    """Ingest's options that shape the store, as the JSON text the store keeps (the batch and
    the threads do not: any batch and any number of ranks write the same store)."""
    return json.dumps({"cell_size": cell_size, "crs": crs or None,
                       "allow_mixed_crs": bool(allow_mixed_crs),
                       "allow_scattered": bool(allow_scattered)}, sort_keys=True)


def file_identity(path: str) -> tuple[str, int, int]:
    """(absolute path, size, modification time in ns) of an input file."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise InputError(f"{path}: no such file" if not os.path.exists(path)
                         else f"{path}: cannot read it: {exc}") from None
    return os.path.abspath(path), st.st_size, st.st_mtime_ns


def why_ingest(store: str, files: list[str], options: str) -> str | None:
    """Why ``store`` cannot stand for ``files`` ingested with ``options`` (None: it can).
    Raises InputError where ``store`` is a file that is not a point store."""
    from .format import read_meta

    if not os.path.exists(store):
        return "there is no store there yet"
    if not _looks_like_a_store(store):
        raise InputError(f"{store}: exists and is not a point store; it is left alone: give "
                         "--store another path")
    try:
        meta = read_meta(store)
    except MpireconError as exc:  # damaged, or another format version: made again
        return f"the store there cannot be used ({exc})"
    made_from = [(s.get("path"), s.get("size"), s.get("mtime_ns")) for s in meta.sources]
    wanted = [file_identity(f) for f in files]
    if [m[0] for m in made_from] != [w[0] for w in wanted]:
        if len(made_from) != len(wanted):
            return (f"it was made from {len(made_from)} file{'s' * (len(made_from) != 1)}, "
                    f"not these {len(wanted)}")
        return f"it was made from other files ({_first_other(made_from, wanted)})"
    for (path, size, mtime), (_, now_size, now_mtime) in zip(made_from, wanted):
        if size is None or mtime is None:
            return "it does not record its inputs' sizes and times (made by an older mpirecon)"
        if (size, mtime) != (now_size, now_mtime):
            what = (f"its size went from {size} to {now_size} bytes" if size != now_size
                    else "it was modified")
            return f"{path} has changed since it was ingested: {what}"
    if meta.ingest_options != options:
        return (f"it was ingested with other options ({meta.ingest_options or 'not recorded'};"
                f" this run asks {options})")
    return None


def is_point_store(path: str) -> bool:
    """Whether ``path`` is given as a store rather than a point file: an HDF5 file (read_meta
    then says what is wrong with it, if anything)."""
    import h5py

    return os.path.isfile(path) and h5py.is_hdf5(path)


def _looks_like_a_store(path: str) -> bool:
    """An HDF5 file with the store's format attribute."""
    import h5py

    if not is_point_store(path):
        return False
    try:
        with h5py.File(path, "r") as f:
            return "format_version" in f.attrs
    except OSError:
        return False


def _first_other(made_from, wanted) -> str:
    for (had, _, _), (want, _, _) in zip(made_from, wanted):
        if had != want:
            return f"{had} where this run gives {want}"
    return ""


@dataclass(frozen=True)
class StoreReady:
    """The store a run reads and how it came to be: reused (``why`` None) or ingested
    (``why`` says why, ``started``/``ended`` the ingest's span, time.perf_counter())."""

    path: str
    files: int
    why: str | None
    started: float
    ended: float

    @property
    def reused(self) -> bool:
        return self.why is None

    def record(self) -> dict:
        """For the report's ``resolved``."""
        return {"path": self.path, "input_files": self.files, "reused": self.reused,
                "why_ingested": self.why,
                "ingest_seconds": None if self.reused else round(self.ended - self.started, 3)}


def store_for_inputs(inputs: list[str], store: str, comm, *, cell_size=None, crs=None,
                     allow_mixed_crs: bool = False, allow_scattered: bool = False,
                     batch: int | None = None, threads: int | None = None,
                     may_ingest: bool = True, vertical_datum: str | None = None) -> StoreReady:
    """Collective: ``store`` reused for the point files and directories ``inputs``, or ingested
    from them on every rank of ``comm`` (ingest.py), with the reason in the log; where
    ``may_ingest`` is False (jobs of an array, which would all ingest at once) a store that
    cannot be reused is an InputError. The same StoreReady, or the same InputError, on every
    rank."""
    from ..parallel.collective import on_root
    from .ingest import DEFAULT_BATCH, ingest
    from .inputs import expand_inputs

    started = time.perf_counter()
    options = options_record(cell_size, crs, allow_mixed_crs, allow_scattered)

    def check():
        files = expand_inputs(inputs)
        if not files:
            raise InputError("no input files given")
        return files, why_ingest(store, files, options)

    files, why = on_root(comm, check)
    rank0 = comm.Get_rank() == 0
    if why is None:
        if rank0:
            log.info("reusing the store %s: made from these %d input files, unchanged since "
                     "(no ingest)", store, len(files))
        return StoreReady(store, len(files), None, started, started)
    if not may_ingest:
        raise InputError(f"{store} cannot stand for these point files ({why}), and --chunks "
                         "jobs never ingest (they would all at once): make it first with "
                         f"'mpirecon ingest ... -o {store}', or with one run without --chunks")
    if rank0:
        log.info("ingesting %d input files into the store %s on %d ranks (%s); later runs "
                 "with the same files reuse it", len(files), store, comm.Get_size(), why)
    ingest(files, store, cell_size=cell_size, comm=comm, batch=batch or DEFAULT_BATCH,
           allow_mixed_crs=allow_mixed_crs, allow_scattered=allow_scattered, threads=threads,
           crs=crs, vertical_datum=vertical_datum)
    return StoreReady(store, len(files), why, started, time.perf_counter())
