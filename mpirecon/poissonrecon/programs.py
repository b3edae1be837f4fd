"""Kazhdan and Hoppe's distributed screened Poisson programs (PoissonReconServer and
PoissonReconClient, PoissonRecon 18.74/18.75, built by scripts/build_poissonrecon.sh): where
they are (built with mpirecon's patches), their command lines, what the server prints, and the
points file they read (slabmesh.py reads the meshes they write).

No MPI here (processes.py runs them on the ranks); the benchmarks and the build's training
solves run them on one machine with run_solver.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time

import numpy as np

from ..errors import ConfigError

PROGRAMS_ENV = "MPIRECON_POISSONRECON"  # a directory holding the two programs
PREFIX_ENV = "MPIRECON_SOLVER_ADDRESS_PREFIX"  # which of rank 0's addresses the clients use
SERVER, CLIENT = "PoissonReconServer", "PoissonReconClient"
# the checkout's build/poissonrecon/ (scripts/build_poissonrecon.sh): mpirecon/poissonrecon/
# is two folders below the checkout
REPO_BUILD = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "build", "poissonrecon")
TOKEN_ENV = "MPIRECON_SOLVER_TOKEN"  # the run's secret, which every connection must send first
REFUSED = "refused a connection"  # what the patched server logs for a connection it drops
# upstream's partition files (a file per partition per slab, all open at once) for the tests;
# bounded (patch level 5) by default
FILES_ENV = "MPIRECON_PARTITION_FILES"
# upstream's merge (the server reads every slab's mesh and writes every slab file) for the
# tests; each client writes its own slab's file (patch level 6) by default
SLAB_FILES_ENV = "MPIRECON_SLAB_FILES"
# "always": the client's padded passes also for a slab without padding, as upstream (patch level
# 8 skips them there), for the tests
PADDED_PASSES_ENV = "MPIRECON_PADDED_PASSES"
# "everywhere": every FEM constraint pass gathers at every node, as upstream (patch level 9
# gathers only where a coefficient reaches when few nodes carry one), for the tests
GATHER_ENV = "MPIRECON_CONSTRAINT_GATHER"
# scripts/build_poissonrecon.sh writes this file beside the programs it builds, with the
# patch level of scripts/patch_poissonrecon.py: programs without it (an upstream build) take
# any connection, size their threads by the node, lower their open-file limit, and have a
# server that grows as slabs x 4^pDepth
PATCH_STAMP = "MPIRECON_PATCH"
PATCH_LEVEL = "9"
# "none" in a build with OpenMP (as build_poissonrecon.sh makes it): one thread, in which the
# solver's sums run in one order and every run gives the same mesh
SERIAL_PARALLEL_TYPE = "2"
FILES_PER_DIR = 1024

POINT_FIELDS = ("x", "y", "z", "nx", "ny", "nz")
POINT_DTYPE = np.dtype([(name, "<f4") for name in POINT_FIELDS])


def find_programs() -> tuple[str, str]:
    """Paths of the server and client: in $MPIRECON_POISSONRECON, else this checkout's
    build/poissonrecon, else on PATH; built with mpirecon's patches (patch_level)."""
    dirs = [os.environ[PROGRAMS_ENV]] if os.environ.get(PROGRAMS_ENV) else [REPO_BUILD]
    found = None
    for d in dirs:
        paths = tuple(os.path.join(d, exe) for exe in (SERVER, CLIENT))
        if all(os.access(p, os.X_OK) for p in paths):
            found = paths
            break
    if found is None:
        on_path = tuple(shutil.which(exe) for exe in (SERVER, CLIENT))
        found = on_path if all(on_path) else None
    if found is None:
        raise ConfigError(f"--solver distributed needs {SERVER} and {CLIENT}: build them with "
                          f"'bash scripts/build_poissonrecon.sh' (into {REPO_BUILD}), or point "
                          f"{PROGRAMS_ENV} at a directory that has them (looked in "
                          f"{', '.join(dirs)} and on PATH)")
    level = patch_level(os.path.dirname(found[0]))
    if level != PATCH_LEVEL:
        raise ConfigError(f"{os.path.dirname(found[0])}: {SERVER} and {CLIENT} are not built "
                          f"with mpirecon's patches (level {PATCH_LEVEL}, found "
                          f"{level or 'none'}: without them the solver takes any connection "
                          "on its port, runs a thread per hardware thread of the node and "
                          "fails on nodes with many cores); rebuild them with "
                          "'bash scripts/build_poissonrecon.sh'")
    return found


def patch_level(directory: str) -> str | None:
    """The patch level build_poissonrecon.sh recorded beside the programs, or None."""
    try:
        with open(os.path.join(directory, PATCH_STAMP)) as fh:
            words = fh.read().split()
    except OSError:
        return None
    return words[0] if words else None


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
                   depth: int, partition_depth: int, samples_per_node: float,
                   point_weight: float, base_depth: int, linear_fit: bool, scale: float = 1.0,
                   port: int = 0, serial: bool = False, address_prefix: str | None = None,
                   keep_separate: bool = True, axis: int = 0) -> list[str]:
    """The server's command line: ``clients`` slabs along ``axis`` (0: x, 1: y: --alignDir)
    over 2^``partition_depth`` partitions, one mesh file per slab (--keepSeparate: no process ever
    writes or reads the whole mesh), densities in the output, the partition and connections
    logged (--verbose 2, which slab_ranges reads). ``address_prefix``: the server announces
    its first address that starts so (a node with several networks: the one the other nodes
    reach). ``keep_separate=False``: one merged mesh instead (the tests compare the two)."""
    cmd = [server, "--in", points, "--tempDir", temp_dir, "--out", out, "--count", str(clients),
           "--port", str(port), "--depth", str(depth), "--pDepth", str(partition_depth),
           "--scale", repr(float(scale)), "--samplesPerNode", repr(float(samples_per_node)),
           "--pointWeight", repr(float(point_weight)), "--baseDepth", str(base_depth),
           "--alignDir", str(axis), "--density", "--verbose", "2",
           # each stage's wall time and peaks (phases.server_phases reads them)
           "--performance",
           # the partition's files spread over folders of at most this many
           "--filesPerDir", str(FILES_PER_DIR)]
    if keep_separate:
        cmd.append("--keepSeparate")
    if linear_fit:
        cmd.append("--linearFit")
    if address_prefix:
        cmd += ["--prefix", address_prefix]
    if serial:
        cmd += ["--parallel", SERIAL_PARALLEL_TYPE]
    return cmd


def client_command(client: str, address: str, port: int, slabs: int = 1,
                   serial: bool = False) -> list[str]:
    """A client that solves ``slabs`` slabs, one after the other (--multi: the memory of one
    slab at a time)."""
    cmd = [client, "--address", address, "--port", str(port), "--multi", str(slabs)]
    if serial:
        cmd += ["--parallel", SERIAL_PARALLEL_TYPE]
    return cmd


_ADDRESS = re.compile(r"^Server Address: (\S+):(\d+)\s*$", re.M)


def server_address(log: str) -> tuple[str, int] | None:
    """(host, port) from the line the server prints once it listens, or None before that."""
    found = _ADDRESS.search(log)
    return (found.group(1), int(found.group(2))) if found else None


_BALANCE = re.compile(r"mpirecon: load balance \(exact search\): (\d+) partitions into (\d+) "
                      r"slabs, largest (\d+) points, (\d+) states, (\d+) comparisons, (\d+) B at "
                      r"most, ([0-9.eE+-]+) s")


def load_balance_said(log: str) -> dict | None:
    """What the patched server says of its load balance (scripts/poissonrecon/
    MpireconBalance.inl): the partitions, slabs, the largest slab's points (with the weights
    its counts were given, patch level 7: plus those, whose sum is ``weights_added``), the
    states it looked at, the bytes it held at most and its seconds; None when the log has no
    such line (upstream's search, or the server has not partitioned yet)."""
    found = _BALANCE.search(log)
    if not found:
        return None
    keys = ("partitions", "slabs", "largest_slab_points", "states", "comparisons", "peak_bytes")
    said = {key: int(value) for key, value in zip(keys, found.groups())}
    said["seconds"] = float(found.group(7))
    # with mpirecon's weights (patch level 7) the counts balanced are points plus weights
    weighted = _WEIGHTED.search(log)
    said["weights_added"] = int(weighted[1]) if weighted else 0
    return said


_WEIGHTED = re.compile(r"mpirecon: load balance weighted: (\d+) added over (\d+) partitions")


_SLAB_FILES = re.compile(r"mpirecon: slab files written by (their clients|the server): (\d+) "
                         r"slabs, (\d+) vertices, (\d+) faces")


def slab_files_said(log: str) -> dict | None:
    """Who wrote the slab files (scripts/poissonrecon/MpireconSlabFiles.inl, patch level 6:
    "their clients", or with MPIRECON_SLAB_FILES=upstream "the server"), and their slabs,
    vertices and faces; None before the merge."""
    found = _SLAB_FILES.search(log)
    if not found:
        return None
    return {"written_by": found[1], "slabs": int(found[2]), "vertices": int(found[3]),
            "faces": int(found[4])}


def slab_ranges(log: str) -> list[tuple[int, int]]:
    """Each slab's [first, end) partition along its axis (in 1/2^pDepth of the cube): the server's
    first 'Range[ i ]: [ a , b )' block (the unpadded ranges; the padded ones follow); empty
    before the server has partitioned."""
    ranges = [(int(a), int(b)) for _, a, b in
              re.findall(r"Range\[ (\d+) \]: \[ (\d+) , (\d+) \)", log)]
    found = re.search(r"Connected to process: \d+ / (\d+)", log)
    if not found:
        return []
    return ranges[:int(found.group(1))]


def slab_starts(log: str) -> list[int]:
    """Where each slab after the first begins, in partitions (slab_ranges)."""
    return [b for _, b in slab_ranges(log)[:-1]]


def run_solver(server_cmd: list[str], client_cmds, env: dict | None = None,
               timeout: float = 3600, client_env: dict | None = None) -> tuple[float, str]:
    """PoissonReconServer (``server_cmd``) and its clients on this machine, outside mpirecon's
    pipeline (which runs them on the ranks: processes.py). The clients start once the server
    says where it listens: ``client_cmds(host, port)`` gives their command lines; they run
    with ``client_env`` (default: ``env``, the server's). Returns the seconds from the
    server's start and its whole log; raises RuntimeError when a process fails, and leaves
    none running."""
    started = time.perf_counter()
    server = subprocess.Popen(server_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, env=env)
    head, clients = [], []
    try:
        while not head or server_address(head[-1]) is None:
            line = server.stdout.readline()
            if not line:
                raise RuntimeError("the server stopped before listening: "
                                   f"{''.join(head)[-3000:]}")
            head.append(line)
        clients = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    text=True, env=env if client_env is None else client_env)
                   for cmd in client_cmds(*server_address(head[-1]))]
        rest, _ = server.communicate(timeout=timeout)
        for c in clients:
            _, err = c.communicate(timeout=120)
            if c.returncode != 0:
                raise RuntimeError(f"a client failed ({c.returncode}): {err[-2000:]}")
    finally:  # a client that died leaves the server waiting, and the other way round
        for proc in (server, *clients):
            if proc.poll() is None:
                proc.kill()
    log = "".join(head) + rest
    if server.returncode != 0:
        raise RuntimeError(f"the server failed ({server.returncode}): {log[-3000:]}")
    return time.perf_counter() - started, log
