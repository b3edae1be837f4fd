"""A rank's finished chunk meshes while they wait for the merged mesh to be written.

No part can be written before rank 0 has planned the seams from every chunk's polylines, so a
rank's finished (trimmed, clipped) meshes must wait for the whole run. Held in memory they add
up over the rank's chunks; with a work directory each one waits on disk instead
(``W/merge/chunk_NNNNNN.npz``, removed once it is written) and the rank holds one chunk at a
time. These files belong to one run only (they depend on the run's global density threshold):
resume never reads them.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .mesh import Mesh

MESH_FIELDS = ("vertices", "triangles", "colors", "normals")


@dataclass
class MeshOnDisk:
    """A finished chunk mesh kept in a file: its counts in memory, its arrays on disk."""

    path: str
    n_vertices: int
    n_triangles: int

    def load(self) -> Mesh:
        try:
            with np.load(self.path) as data:
                arrays = {k: data[k] for k in data.files}
            return Mesh(arrays["vertices"], arrays["triangles"], arrays.get("colors"),
                        arrays.get("normals"))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise InputError(f"{self.path}: a finished chunk mesh is unreadable ({exc})") \
                from None

    def remove(self) -> None:
        try:
            os.remove(self.path)
        except FileNotFoundError:
            pass


def spill(mesh: Mesh, directory: str, chunk_id: int) -> MeshOnDisk:
    """Write ``mesh`` under ``directory`` (temporary name, renamed) and return its handle."""
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, f"chunk_{chunk_id:06d}.npz")
    tmp = f"{path}.tmp-{os.getpid()}"
    arrays = {k: getattr(mesh, k) for k in MESH_FIELDS if getattr(mesh, k) is not None}
    try:
        with open(tmp, "wb") as fh:  # a file object: np.savez would add ".npz" to a bare name
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise InputError(f"{path}: cannot keep a finished chunk mesh: {exc}") from None
    return MeshOnDisk(path, mesh.n_vertices, mesh.n_triangles)


def loaded(mesh: Mesh | MeshOnDisk) -> Mesh:
    return mesh.load() if isinstance(mesh, MeshOnDisk) else mesh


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
        self._taken: set[int] = set()

    def __iter__(self):
        return iter(sorted(self._results))

    def __len__(self) -> int:
        return len(self._results)

    def __contains__(self, cid) -> bool:  # Mapping's would make the part
        return cid in self._results

    def __getitem__(self, cid: int) -> Mesh:
        if cid in self._taken:
            raise RuntimeError(f"chunk {cid}: its final part was already taken")
        self._taken.add(cid)
        result = self._results[cid]
        try:
            return self._make(result)
        finally:
            let_go(result.mesh)
            result.mesh = None
