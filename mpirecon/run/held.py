"""A rank's finished chunk meshes while they wait for the merged mesh to be written.

No part can be written before rank 0 has planned the seams from every chunk's polylines, so a
rank's finished (trimmed, clipped) meshes must wait for the whole run. Held in memory they add
up over the rank's chunks; with a work directory each one waits on disk instead
(``W/merge/chunk_NNNNNN.npz``, workdir.keep_mesh; removed once it is written) and the rank
holds one chunk at a time.

The stage-1 surfaces wait the same way, for the density threshold: run/waiting.py.
"""

from __future__ import annotations

from collections.abc import Mapping

from ..geometry.mesh import Mesh
from .workdir import MeshOnDisk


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

