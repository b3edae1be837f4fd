"""A chunk's surface between the two stages, waiting for the one density threshold.

No chunk can be trimmed before every chunk's densities are in (one threshold for all, so that
neighbours trim alike at their seams), so every stage-1 surface waits. Where it waits is
chosen once per run (``keeper_for``):

    in memory       the surface itself (a chunk-by-chunk run without a work directory)
    on disk         the distributed solve's cuts, in the rank's held directory beside the
                    solver's files: in memory they would add up to the rank's whole share
                    of the mesh (3.7 GB per rank at 50 M points on 2 ranks)
    work directory  a chunk-by-chunk run with --workdir: the surface is kept there anyway
                    (W/chunks, for --resume and 'mpirecon merge'), so it is read back

Each kind gives the same ``WaitingSurface``: the figures the report needs, the densities that
count towards the threshold (the rest of the surface stays where it waits) and ``take()``,
which brings the surface back once.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..atomic import write_atomically
from ..errors import InputError
from ..geometry.mesh import Mesh
from ..surface.chunk import ChunkSurface, surface_summary
from .workdir import UNREADABLE, WorkDir, save_npz

# a surface's arrays, each saved when it is not None (the mesh's under "mesh_")
_MESH_ARRAYS = ("vertices", "triangles", "colors", "normals")
_SURFACE_ARRAYS = ("densities", "keep", "counted", "ids", "probes")


@dataclass
class WaitingSurface:
    """A stage-1 surface while it waits: its chunk and figures, the densities that count
    towards the threshold (``counted``: a cut of the shared mesh counts only its core box's,
    so each vertex counts once; None without densities), and how it comes back."""

    chunk: object
    counted: np.ndarray | None
    points: int
    points_read: int
    seconds: float
    details: dict
    n_vertices: int
    n_triangles: int
    back: Callable[[], ChunkSurface]
    started: float | None = None
    reused: bool = False

    def take(self) -> ChunkSurface:
        """The surface back (from memory, the held directory or the work directory), with
        when its chunk started and whether it was reused."""
        surface = self.back()
        self.back = _taken(self.chunk.id)
        surface.started, surface.reused = self.started, self.reused
        return surface

    def summary(self, rank: int) -> dict:
        return surface_summary(self, rank, self.n_vertices, self.n_triangles)


def waiting(surface: ChunkSurface, back: Callable[[], ChunkSurface]) -> WaitingSurface:
    """``surface``'s figures and counted densities, waiting to come back by ``back``."""
    counted = surface.densities
    if counted is not None and surface.counted is not None:
        counted = counted[surface.counted]
    return WaitingSurface(surface.chunk, counted, surface.points, surface.points_read,
                          surface.seconds, surface.details, surface.mesh.n_vertices,
                          surface.mesh.n_triangles, back, surface.started, surface.reused)


class InMemory:
    """The surfaces wait as they are."""

    where = "in memory"
    back_stage = None  # no time is spent bringing one back

    def keep(self, surface: ChunkSurface) -> WaitingSurface:
        return waiting(surface, lambda: surface)


class OnDisk:
    """Each surface waits in ``directory`` (written under a temporary name, then renamed);
    the file goes once the surface is back."""

    where = "on disk"
    back_stage = "surface from disk"

    def __init__(self, directory: str):
        self.directory = directory

    def keep(self, surface: ChunkSurface) -> WaitingSurface:
        path = os.path.join(self.directory, f"surface_{surface.chunk.id:06d}.npz")
        arrays = {f"mesh_{k}": getattr(surface.mesh, k) for k in _MESH_ARRAYS}
        arrays.update({k: getattr(surface, k) for k in _SURFACE_ARRAYS})
        if surface.ground is not None:
            arrays["area_probes"] = surface.ground[0]
        try:
            os.makedirs(self.directory, exist_ok=True)
            write_atomically(path, lambda tmp: save_npz(tmp, {k: v for k, v in arrays.items()
                                                            if v is not None}))
        except OSError as exc:
            raise InputError(f"{path}: cannot keep a chunk surface on disk: {exc}") from None
        ground = surface.ground
        head = dict(chunk=surface.chunk, points=surface.points,
                    points_read=surface.points_read, seconds=surface.seconds,
                    details=surface.details, area=ground[1] if ground is not None else None)
        return waiting(surface, lambda: _load(path, head))


class InWorkDir:
    """Each surface waits in the work directory, where the run keeps it anyway (the caller
    saves it); only its counted densities stay in memory."""

    where = "in the work directory"
    back_stage = "surface from disk"

    def __init__(self, workdir: WorkDir, digest: str, with_colours: bool):
        self.workdir, self.digest, self.with_colours = workdir, digest, with_colours

    def keep(self, surface: ChunkSurface) -> WaitingSurface:
        return waiting(surface, self._back(surface.chunk))

    def found(self, chunk):
        """The chunk's kept stage-1 outcome with this configuration: a WaitingSurface (its
        densities read, the rest left on disk), a ChunkResult "empty", or None."""
        kept = self.workdir.load(chunk, self.digest, self.with_colours, densities_only=True)
        if isinstance(kept, dict):  # the surface's figures and densities
            return WaitingSurface(chunk, back=self._back(chunk), **kept)
        return kept

    def _back(self, chunk) -> Callable[[], ChunkSurface]:
        return lambda: self.workdir.load(chunk, self.digest, self.with_colours)


def keeper_for(workdir: WorkDir | None, digest: str, with_colours: bool,
               held_dir: str | None):
    """Where this run's surfaces wait: the work directory where there is one, else the
    rank's held directory where there is one, else memory."""
    if workdir is not None:
        return InWorkDir(workdir, digest, with_colours)
    if held_dir is not None:
        return OnDisk(held_dir)
    return InMemory()


def _load(path: str, head: dict) -> ChunkSurface:
    """A surface that waited on disk, back; its file removed (each waits once)."""
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except UNREADABLE as exc:
        raise InputError(f"{path}: a waiting chunk surface is unreadable ({exc})") from None
    finally:
        try:
            os.remove(path)
        except FileNotFoundError:
            pass
    mesh = Mesh(*(arrays.get(f"mesh_{k}") for k in _MESH_ARRAYS))
    ground = (arrays["area_probes"], head["area"]) if "area_probes" in arrays else None
    return ChunkSurface(head["chunk"], mesh, arrays.get("densities"), arrays.get("keep"),
                        head["points"], head["points_read"], head["seconds"], head["details"],
                        counted=arrays.get("counted"), ids=arrays.get("ids"),
                        probes=arrays.get("probes"), ground=ground)


def _taken(chunk_id: int) -> Callable[[], ChunkSurface]:
    def again() -> ChunkSurface:
        raise RuntimeError(f"chunk {chunk_id}: its waiting surface was already taken")
    return again
