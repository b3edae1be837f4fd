"""A rank's finished chunk meshes while they wait for the merged mesh to be written.

No part can be written before rank 0 has planned the seams from every chunk's polylines, so a
rank's finished (trimmed, clipped) meshes must wait for the whole run. Held in memory they add
up over the rank's chunks; with a work directory each one waits on disk instead
(``W/merge/chunk_NNNNNN.npz``, workdir.keep_mesh; removed once it is written) and the rank
holds one chunk at a time.

The distributed solve's cuts wait the same way between the two stages (SurfaceOnDisk): the
one density threshold needs every chunk's densities before any chunk can be trimmed, and a
rank's cuts held in memory add up to its whole share of the mesh (3.7 GB per rank at 50 M
points on 2 ranks, docs/performance.md); on disk only the densities that count stay.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping

import numpy as np

from ..atomic import write_atomically
from ..errors import InputError
from ..geometry.mesh import Mesh
from ..surface.chunk import ChunkSurface, surface_summary
from .workdir import UNREADABLE, MeshOnDisk, save_npz

# a surface's arrays, each saved when it is not None (the mesh's under "mesh_")
_MESH_ARRAYS = ("vertices", "triangles", "colors", "normals")
_SURFACE_ARRAYS = ("densities", "keep", "counted", "ids", "probes")


def let_go(mesh: Mesh | MeshOnDisk | None) -> None:
    if isinstance(mesh, MeshOnDisk):
        mesh.remove()


class LazyParts(Mapping):
    """This rank's chunks in their final form, made one at a time when a writer asks for one
    (``make(chunk_result) -> part``), so that a rank holds one part at a time whatever number
    of chunks it owns. Each part can be taken once: taking it lets the chunk's mesh go."""

    def __init__(self, results, make):
        self._results = {r.chunk.id: r for r in results}
        self._make = make

    def __iter__(self):
        return iter(sorted(self._results))

    def __len__(self) -> int:
        return len(self._results)

    def __contains__(self, cid) -> bool:  # Mapping's would make the part
        return cid in self._results

    def __getitem__(self, cid: int) -> Mesh:
        result = self._results[cid]
        if result.mesh is None:
            raise RuntimeError(f"chunk {cid}: its final part was already taken")
        try:
            return self._make(result)
        finally:
            let_go(result.mesh)
            result.mesh = None


@dataclasses.dataclass
class SurfaceOnDisk:
    """A chunk's cut of the shared mesh waiting on disk for the agreed density threshold:
    in memory only its counted densities (what the threshold needs) and its figures."""

    chunk: object
    densities: np.ndarray | None  # the counted ones only: counted is None
    path: str
    points: int
    points_read: int
    seconds: float
    details: dict
    n_vertices: int
    n_triangles: int
    area: float | None
    started: float | None = None
    reused: bool = False
    counted = None

    def load(self) -> ChunkSurface:
        """The surface back, its file removed (each waits once)."""
        try:
            with np.load(self.path) as data:
                arrays = {k: data[k] for k in data.files}
        except UNREADABLE as exc:
            raise InputError(f"{self.path}: a waiting chunk surface is unreadable ({exc})") \
                from None
        finally:
            _remove(self.path)
        mesh = Mesh(*(arrays.get(f"mesh_{k}") for k in _MESH_ARRAYS))
        ground = (arrays["area_probes"], self.area) if "area_probes" in arrays else None
        return ChunkSurface(self.chunk, mesh, arrays.get("densities"), arrays.get("keep"),
                            self.points, self.points_read, self.seconds, self.details,
                            started=self.started, reused=self.reused,
                            counted=arrays.get("counted"), ids=arrays.get("ids"),
                            probes=arrays.get("probes"), ground=ground)

    def summary(self, rank: int) -> dict:
        return surface_summary(self, rank, self.n_vertices, self.n_triangles)


def surface_to_disk(surface: ChunkSurface, directory: str) -> SurfaceOnDisk:
    """Write ``surface`` under ``directory`` (temporary name, renamed) and keep in memory only
    what the threshold and the report need."""
    path = os.path.join(directory, f"surface_{surface.chunk.id:06d}.npz")
    arrays = {f"mesh_{k}": getattr(surface.mesh, k) for k in _MESH_ARRAYS}
    arrays.update({k: getattr(surface, k) for k in _SURFACE_ARRAYS})
    if surface.ground is not None:
        arrays["area_probes"] = surface.ground[0]
    try:
        os.makedirs(directory, exist_ok=True)
        write_atomically(path, lambda tmp: save_npz(tmp, {k: v for k, v in arrays.items()
                                                        if v is not None}))
    except OSError as exc:
        raise InputError(f"{path}: cannot keep a chunk surface on disk: {exc}") from None
    counted = surface.densities
    if counted is not None and surface.counted is not None:
        counted = counted[surface.counted]
    return SurfaceOnDisk(surface.chunk, counted, path, surface.points, surface.points_read,
                         surface.seconds, surface.details, surface.mesh.n_vertices,
                         surface.mesh.n_triangles,
                         surface.ground[1] if surface.ground is not None else None,
                         surface.started, surface.reused)


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass
