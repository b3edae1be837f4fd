"""Kazhdan and Hoppe's distributed screened Poisson programs (PoissonReconServer and
PoissonReconClient, PoissonRecon 18.74/18.75, built by scripts/build_poissonrecon.sh): where
they are, their command lines, what the server prints, and the PLY files they read and write.

No MPI here (processes.py runs them on the ranks); the slab benchmark uses the same pieces.
"""

from __future__ import annotations

import os
import re
import shutil

import numpy as np

from ..errors import ConfigError, InputError

PROGRAMS_ENV = "MPIRECON_POISSONRECON"  # a directory holding the two programs
PREFIX_ENV = "MPIRECON_SOLVER_ADDRESS_PREFIX"  # which of rank 0's addresses the clients use
SERVER, CLIENT = "PoissonReconServer", "PoissonReconClient"
# the checkout's build/poissonrecon/ (scripts/build_poissonrecon.sh): mpirecon/poissonrecon/
# is two folders below the checkout
REPO_BUILD = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "build", "poissonrecon")
PARTITION_DEPTH = 5  # the server's default --pDepth: slab boundaries are multiples of 1/32
# "none" in a build with OpenMP (as build_poissonrecon.sh makes it): one thread, in which the
# solver's sums run in one order and every run gives the same mesh
SERIAL_PARALLEL_TYPE = "2"

POINT_FIELDS = ("x", "y", "z", "nx", "ny", "nz")
POINT_DTYPE = np.dtype([(name, "<f4") for name in POINT_FIELDS])


def find_programs() -> tuple[str, str]:
    """Paths of the server and client: in $MPIRECON_POISSONRECON, else this checkout's
    build/poissonrecon, else on PATH."""
    dirs = [os.environ[PROGRAMS_ENV]] if os.environ.get(PROGRAMS_ENV) else [REPO_BUILD]
    for d in dirs:
        paths = tuple(os.path.join(d, exe) for exe in (SERVER, CLIENT))
        if all(os.access(p, os.X_OK) for p in paths):
            return paths
    on_path = tuple(shutil.which(exe) for exe in (SERVER, CLIENT))
    if all(on_path):
        return on_path
    raise ConfigError(f"--solver distributed needs {SERVER} and {CLIENT}: build them with "
                      f"'bash scripts/build_poissonrecon.sh' (into {REPO_BUILD}), or point "
                      f"{PROGRAMS_ENV} at a directory that has them (looked in "
                      f"{', '.join(dirs)} and on PATH)")


def points_header(count: int) -> bytes:
    """Header of the binary PLY of float32 positions and normals that the server reads."""
    return ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {count}\n"
            + "".join(f"property float {n}\n" for n in POINT_FIELDS)
            + "end_header\n").encode("ascii")


def point_records(xyz: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The points as the PLY's records (positions already relative to the solver's cube)."""
    rows = np.empty(len(xyz), dtype=POINT_DTYPE)
    for i, name in enumerate(POINT_FIELDS):
        rows[name] = (xyz if i < 3 else normals)[:, i % 3]
    return rows


def write_points_ply(path: str, xyz: np.ndarray, normals: np.ndarray) -> None:
    """One process's points PLY (the pipeline writes it from all ranks with MPI-IO)."""
    with open(path, "wb") as fh:
        fh.write(points_header(len(xyz)))
        fh.write(point_records(xyz, normals).tobytes())


def server_command(server: str, points: str, temp_dir: str, out: str, clients: int, *,
                   depth: int, samples_per_node: float, point_weight: float, base_depth: int,
                   linear_fit: bool, scale: float = 1.0, port: int = 0,
                   serial: bool = False, address_prefix: str | None = None) -> list[str]:
    """The server's command line: slabs along x (--alignDir 0), densities in the output,
    the partition and connections logged (--verbose 2, which slab_starts reads).
    ``address_prefix``: the server announces its first address that starts so (a node with
    several networks: the one the other nodes reach)."""
    cmd = [server, "--in", points, "--tempDir", temp_dir, "--out", out, "--count", str(clients),
           "--port", str(port), "--depth", str(depth), "--scale", repr(float(scale)),
           "--samplesPerNode", repr(float(samples_per_node)),
           "--pointWeight", repr(float(point_weight)), "--baseDepth", str(base_depth),
           "--alignDir", "0", "--density", "--verbose", "2"]
    if linear_fit:
        cmd.append("--linearFit")
    if address_prefix:
        cmd += ["--prefix", address_prefix]
    if serial:
        cmd += ["--parallel", SERIAL_PARALLEL_TYPE]
    return cmd


def client_command(client: str, address: str, port: int, serial: bool = False) -> list[str]:
    cmd = [client, "--address", address, "--port", str(port)]
    if serial:
        cmd += ["--parallel", SERIAL_PARALLEL_TYPE]
    return cmd


_ADDRESS = re.compile(r"^Server Address: (\S+):(\d+)\s*$", re.M)


def server_address(log: str) -> tuple[str, int] | None:
    """(host, port) from the line the server prints once it listens, or None before that."""
    found = _ADDRESS.search(log)
    return (found.group(1), int(found.group(2))) if found else None


def slab_starts(log: str) -> list[int]:
    """Where each slab after the first begins, in 1/2^PARTITION_DEPTH of the cube along x:
    from the server's first 'Range[ i ]: [ a , b )' block (the unpadded ranges; the padded
    ones follow)."""
    ranges = [(int(a), int(b)) for _, a, b in
              re.findall(r"Range\[ (\d+) \]: \[ (\d+) , (\d+) \)", log)]
    found = re.search(r"Connected to process: \d+ / (\d+)", log)
    if not found:
        return []
    return [b for _, b in ranges[:int(found.group(1))][:-1]]


def read_server_mesh(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The server's output: float32 x, y, z and density ('value') per vertex, then polygons
    (int32 count and indices). Returns float32 vertices and densities (memory-mapped) and the
    polygons as triangles: triangles as they are, larger polygons fanned from their first
    corner (a fan keeps every polygon edge, so open-edge counts are the polygon mesh's)."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if not head.startswith(b"ply\n") or b"end_header\n" not in head:
        raise InputError(f"{path}: not a PLY file with a header the solver writes")
    end = head.index(b"end_header\n") + len(b"end_header\n")
    vertex_props, counts, element = [], {}, None
    for line in head[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if words[:1] == ["format"] and words[1:2] != ["binary_little_endian"]:
            raise InputError(f"{path}: {line!r}, expected binary_little_endian")
        if words[:1] == ["element"]:
            element = words[1]
            counts[element] = int(words[2])
        elif words[:1] == ["property"] and element == "vertex":
            if words[1] != "float":
                raise InputError(f"{path}: vertex property {line!r} is not float")
            vertex_props.append(words[-1])
        elif words[:1] == ["property"] and element == "face" and words[2:4] != ["int", "int"]:
            raise InputError(f"{path}: face property {line!r}, expected a list int int")
    if vertex_props != ["x", "y", "z", "value"]:
        raise InputError(f"{path}: vertex properties {vertex_props}, expected x y z value")
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    size = os.path.getsize(path)
    if size < end + nv * 16:
        raise InputError(f"{path}: {size} bytes, too short for {nv} vertices")
    vertex = (np.memmap(path, dtype="<f4", mode="r", offset=end, shape=(nv, 4)) if nv
              else np.zeros((0, 4), "<f4"))
    n_ints = (size - end - nv * 16) // 4
    ints = (np.memmap(path, dtype="<i4", mode="r", offset=end + nv * 16, shape=(n_ints,))
            if n_ints else np.zeros(0, "<i4"))
    triangles = polygons_to_triangles(ints, nf)
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= nv):
        raise InputError(f"{path}: a face refers to a vertex that is not there")
    return vertex[:, :3], vertex[:, 3], triangles


def polygons_to_triangles(ints: np.ndarray, n_polygons: int) -> np.ndarray:
    """Polygons stored as [count, i0, i1, ...] one after another, as triangles: when every
    polygon is a triangle (the solver's usual output) a reshape, otherwise fanned from each
    polygon's first corner: (i0, i1, i2), (i0, i2, i3), ..."""
    if n_polygons == 0:
        return np.zeros((0, 3), np.int64)
    if len(ints) == 4 * n_polygons and np.all(ints[::4] == 3):
        return np.asarray(ints).reshape(-1, 4)[:, 1:].astype(np.int64)
    ints = np.asarray(ints)
    starts = np.zeros(n_polygons, dtype=np.int64)
    sizes = np.zeros(n_polygons, dtype=np.int64)
    at = 0
    for k in range(n_polygons):
        if at >= len(ints):
            raise InputError(f"the solver's mesh ends after {k} of {n_polygons} polygons")
        n = int(ints[at])
        starts[k], sizes[k] = at + 1, n
        at += 1 + n
    if at > len(ints):
        raise InputError("the solver's mesh ends inside its last polygon")
    if (sizes < 3).any():
        raise InputError("the solver's mesh has a polygon with fewer than 3 corners")
    out = []
    for n in np.unique(sizes):
        first = starts[sizes == n]
        for j in range(1, n - 1):
            out.append(np.stack([ints[first], ints[first + j], ints[first + j + 1]], axis=1))
    return np.concatenate(out).astype(np.int64)
