"""The merged mesh written into one file by rank 0 as the chunks arrive (parallel/streaming.py):
the part every single-file writer shares. The writer (PLY, glTF binary, OBJ) is made on rank 0
over a file opened under a temporary name; it takes each chunk's part in chunk-id order, then
the seam strips; the file is renamed when complete, and removed on any error, which every rank
then raises as OutputError. The layout (merge/layout.py) gives every part's first vertex and
face, so a writer whose records have a fixed size seeks to them; the others append."""

from __future__ import annotations

import os

from ..atomic import temporary_name
from ..errors import MpireconError, OutputError
from .frame import Frame

WRITE_ERRORS = (OSError, ValueError, MpireconError)  # what a write may raise: said, not crashed


def write_streamed(comm, path: str, parts, layout, fields: tuple[bool, bool], make_writer,
                   frame: Frame | None = None) -> None:
    """Collective. ``parts``: this rank's chunks in final form (a LazyParts); ``layout`` on
    rank 0 (None elsewhere); ``fields``: whether colours and normals travel;
    ``make_writer(fh, layout, frame)`` (rank 0) the writer, with ``part(plan, mesh)``,
    ``strips(faces)`` and ``finish()``."""
    from ..parallel.streaming import stream_parts

    state = {"writer": None, "fh": None, "error": None}
    tmp = None
    if comm.Get_rank() == 0:
        tmp = temporary_name(path)
        try:
            state["fh"] = open(tmp, "w+b")
            state["writer"] = make_writer(state["fh"], layout, frame or Frame())
        except WRITE_ERRORS as exc:
            state["error"] = _words(path, exc)

    def sink(cid, mesh):
        if state["error"] is not None:
            return state["error"]
        try:
            state["writer"].part(layout.parts[cid], mesh)
        except WRITE_ERRORS as exc:
            return _words(path, exc)
        return None

    error = stream_parts(comm, parts, sink, fields)
    if comm.Get_rank() == 0:
        error = _finish(path, tmp, state, error, layout)
    error = comm.bcast(error, root=0)
    if error is not None:
        raise OutputError(error)


def _words(path: str, exc: BaseException) -> str:
    return str(exc) if isinstance(exc, MpireconError) else f"{path}: cannot write the mesh: {exc}"


def _finish(path, tmp, state, error, layout):
    """Rank 0: the strips and the writer's last words, then close and rename (or remove the
    temporary file)."""
    if error is None:
        try:
            state["writer"].strips(layout.strip_faces)
            state["writer"].finish()
        except WRITE_ERRORS as exc:
            error = _words(path, exc)
    if state["fh"] is not None:
        try:
            state["fh"].close()
        except OSError as exc:
            error = error or _words(path, exc)
    if error is None:
        try:
            os.replace(tmp, path)
        except OSError as exc:
            error = _words(path, exc)
    if tmp is not None and os.path.exists(tmp):
        os.remove(tmp)
    return error
