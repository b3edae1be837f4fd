"""The work directory: every finished chunk's surface and status, kept so that a run resumes
without redoing what is done and independent chunk jobs can be merged later.

    W/run.json                   the store, the configuration and its hash (the first job's)
    W/chunks/chunk_000012.npz    the chunk's surface before trimming and clipping (stage 1)
    W/chunks/chunk_000012.json   its status (done, empty or failed), message, hash, rank, time
    W/logs/chunk_000012.log      what happened while it was processed (tracebacks included)
    W/merge/chunk_000012.npz     the chunk's finished mesh, while this run's write waits

What is kept is stage 1 (chunk.surface_chunk): the one expensive step, and the last one that
needs nothing from the other chunks. Trimming by the global density threshold, clipping and the
seams need every chunk, so they are redone by the merge, which is fast.

Every file is written under a temporary name and renamed, the surface before its status: a
status file that says "done" always has its surface beside it, and a job killed at any moment
leaves either the old state or the new one, never half a file.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import time
import zipfile
from dataclasses import dataclass

import numpy as np

from .._version import __version__
from ..atomic import write_atomically
from ..config import ReconstructionConfig, config_from_dict
from ..errors import ConfigError, InputError
from ..geometry.mesh import Mesh
from ..surface.chunk import ChunkResult, ChunkSurface

# Settings that change how a run goes but not what it computes stay out of the hash.
NOT_HASHED = ("threads", "on_chunk_error", "chunk_timeout", "solve_timeout",
              "max_memory_per_rank", "force",
              "min_coverage")


def config_hash(config: ReconstructionConfig, meta) -> str:
    """What the chunks' surfaces depend on: the configuration, the store's points (by their
    count, extent, index and attributes) and the code's version."""
    settings = {k: v for k, v in config.as_dict().items() if k not in NOT_HASHED}
    identity = {"points": meta.point_count, "bbox": list(meta.bbox),
                "cell_size": meta.cell_size, "cell_shape": list(meta.cell_shape),
                "attributes": sorted(meta.attributes),
                "surface_z": list(meta.surface_z) if meta.surface_z else None}
    text = json.dumps({"config": settings, "store": identity, "version": __version__},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# what a damaged or truncated .npz raises on reading
UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


@dataclass
class MeshOnDisk:
    """A finished (trimmed, clipped) chunk mesh waiting in ``W/merge/`` for the write
    (held.py): its counts in memory, its arrays on disk. One run's only: resume never reads
    it (it depends on the run's global density threshold)."""

    path: str
    n_vertices: int
    n_triangles: int

    def load(self) -> Mesh:
        try:
            with np.load(self.path) as data:
                return Mesh(data["vertices"], data["triangles"],
                            data["colors"] if "colors" in data.files else None,
                            data["normals"] if "normals" in data.files else None,
                            data["classes"] if "classes" in data.files else None)
        except UNREADABLE as exc:
            raise InputError(f"{self.path}: a finished chunk mesh is unreadable ({exc})") \
                from None

    def remove(self) -> None:
        try:
            os.remove(self.path)
        except FileNotFoundError:
            pass


def keep_mesh(mesh: Mesh, directory: str, chunk_id: int) -> MeshOnDisk:
    """Write a finished chunk mesh under ``directory`` (temporary name, renamed)."""
    path = os.path.join(directory, f"chunk_{chunk_id:06d}.npz")
    arrays = {k: getattr(mesh, k) for k in ("vertices", "triangles", "colors", "normals",
                                            "classes")
              if getattr(mesh, k) is not None}
    try:
        os.makedirs(directory, exist_ok=True)
        write_atomically(path, lambda tmp: save_npz(tmp, arrays))
    except OSError as exc:
        raise InputError(f"{path}: cannot keep a finished chunk mesh: {exc}") from None
    return MeshOnDisk(path, mesh.n_vertices, mesh.n_triangles)


def _finished(status: dict | None, digest: str) -> bool:
    """Done or empty with this configuration (a failed chunk is redone)."""
    return bool(status) and status.get("hash") == digest and \
        status.get("status") in ("done", "empty")


def _write_json(path: str, value: dict) -> None:
    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(value, fh, indent=1, default=str)
            fh.write("\n")
    write_atomically(path, write)


class WorkDir:
    def __init__(self, path: str):
        self.path = path
        self.chunk_dir = os.path.join(path, "chunks")
        self.log_dir = os.path.join(path, "logs")
        self.merge_dir = os.path.join(path, "merge")  # one run's finished meshes (held.py)

    def remove_merge_dir(self) -> None:
        """Once this rank's finished meshes are written (or given up): the empty directory
        goes; while another rank's files are still in it, that rank removes it."""
        try:
            os.rmdir(self.merge_dir)
        except OSError:
            pass

    # -- the run -----------------------------------------------------------------------------
    @property
    def run_file(self) -> str:
        return os.path.join(self.path, "run.json")

    def prepare(self, store: str, config: ReconstructionConfig, meta) -> str:
        """Rank 0, before any chunk: create the directory or check that it belongs to this
        configuration; the hash. Chunks of another configuration are never mixed in."""
        digest = config_hash(config, meta)
        try:
            os.makedirs(self.chunk_dir, exist_ok=True)
            os.makedirs(self.log_dir, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{self.path}: cannot create the work directory: {exc}") from None
        if os.path.exists(self.run_file):
            theirs = self.read_run()
            if theirs["hash"] != digest:
                raise ConfigError(
                    f"{self.path} holds chunks of another run (configuration hash "
                    f"{theirs['hash']}, this run's is {digest}: a different store, grid or "
                    "parameter); use a new --workdir or remove that one")
            return digest
        try:
            _write_json(self.run_file, {"hash": digest, "store": os.path.abspath(store),
                                        "configuration": config.as_dict(),
                                        "mpirecon_version": __version__,
                                        "created": time.strftime("%Y-%m-%dT%H:%M:%S")})
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write run.json: {exc}") from None
        return digest

    def read_run(self) -> dict:
        try:
            with open(self.run_file) as fh:
                run = json.load(fh)
            run["hash"], run["store"], run["configuration"]  # noqa: B018 - the keys must exist
            return run
        except FileNotFoundError:
            raise InputError(f"{self.path}: not a work directory (no run.json); make one with "
                             "'mpirecon reconstruct ... --workdir'") from None
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{self.run_file}: unreadable: {exc}") from None

    def run_config(self) -> tuple[str, ReconstructionConfig, str]:
        """(store, configuration, hash) of the run that made this directory."""
        run = self.read_run()
        try:
            config = config_from_dict(run["configuration"])
        except (TypeError, ValueError) as exc:
            raise InputError(f"{self.run_file}: configuration unreadable: {exc}") from None
        return run["store"], config, run["hash"]

    # -- the chunks --------------------------------------------------------------------------
    def _base(self, chunk_id: int) -> str:
        return os.path.join(self.chunk_dir, f"chunk_{chunk_id:06d}")

    def chunk_log(self, chunk_id: int) -> str:
        return os.path.join(self.log_dir, f"chunk_{chunk_id:06d}.log")

    def status(self, chunk_id: int) -> dict | None:
        try:
            with open(self._base(chunk_id) + ".json") as fh:
                return json.load(fh)
        except (OSError, ValueError):
            return None  # missing or unreadable: the chunk is not done

    def save(self, got, digest: str, rank: int) -> None:
        """Keep one chunk's stage-1 outcome: a ChunkSurface (done), or a ChunkResult (empty or
        failed, with its message)."""
        base = self._base(got.chunk.id)
        status = {"id": got.chunk.id, "hash": digest, "rank": rank, "host": socket.gethostname(),
                  "points": got.points, "points_read": got.points_read,
                  "seconds": round(got.seconds, 3), "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if isinstance(got, ChunkSurface):
            arrays = {"vertices": got.mesh.vertices, "triangles": got.mesh.triangles}
            if got.mesh.colors is not None:
                arrays["colors"] = got.mesh.colors
            if got.densities is not None:
                arrays["densities"], arrays["keep"] = got.densities, got.keep
            if got.probes is not None:
                arrays["probes"] = got.probes
            if got.ground is not None:
                arrays["area_probes"] = got.ground[0]
                status["area"] = got.ground[1]
            write_atomically(base + ".npz", lambda tmp: save_npz(tmp, arrays))
            status.update(status="done", details=got.details, vertices=got.mesh.n_vertices,
                          triangles=got.mesh.n_triangles)
        else:
            status.update(status=got.status, message=got.message)
        _write_json(base + ".json", status)

    def load(self, chunk, digest: str, with_colours: bool, densities_only: bool = False):
        """The chunk's kept stage-1 outcome (ChunkSurface, or ChunkResult "empty"), or None when
        it is not finished with this configuration. ``densities_only``: instead of a
        ChunkSurface its figures and densities (waiting.WaitingSurface's fields: the surface
        is left on disk)."""
        status = self.status(chunk.id)
        if not _finished(status, digest):
            return None
        if status["status"] == "empty":
            return ChunkResult(chunk, Mesh.empty(with_colours), "empty", status["points"],
                               status["points_read"], status["seconds"],
                               message=status.get("message", ""))
        try:
            with np.load(self._base(chunk.id) + ".npz") as data:
                if densities_only:  # npz members are read on access: only this one is
                    return {"counted": data["densities"] if "densities" in data.files else None,
                            "points": status["points"], "points_read": status["points_read"],
                            "seconds": status["seconds"], "details": status.get("details", {}),
                            "n_vertices": status["vertices"], "n_triangles": status["triangles"]}
                arrays = {k: data[k] for k in data.files}
        except UNREADABLE as exc:
            raise InputError(f"{self._base(chunk.id)}.npz: unreadable ({exc})") from None
        mesh = Mesh(arrays["vertices"], arrays["triangles"], arrays.get("colors"))
        return ChunkSurface(chunk, mesh, arrays.get("densities"), arrays.get("keep"),
                            status["points"], status["points_read"], status["seconds"],
                            status.get("details", {}), probes=arrays.get("probes"),
                            ground=(arrays["area_probes"], status["area"])
                            if "area_probes" in arrays else None)


def save_npz(path: str, arrays: dict) -> None:
    with open(path, "wb") as fh:  # a file object: np.savez would add ".npz" to a bare name
        np.savez(fh, **arrays)
