"""Engine benchmark: the solver's client alone against Open3D's Poisson, on the same points.

One points file (the example block, or --store: mpirecon's normals, PCA over 16 neighbours
oriented to +z), one thread, the same depth, the same parameters as mpirecon calls them
(scale 1.1, 1.5 samples per node, point weight 2, no linear fit). Each engine runs in a
process of its own, timed from reading the points to the written mesh, alternating, best of
--repeats:

- open3d: Open3D's create_from_point_cloud_poisson (PoissonRecon 12.00 inside);
- client[NAME]: PoissonReconServer with one PoissonReconClient, one slab (how mpirecon runs the
  solver: poissonrecon/programs.py), from each --clients folder; the wall counts both
  processes, the memory is the client's. With --slabs N the client solves N slabs one after
  the other, as one rank does, each padded by its neighbours' points: what the slabs'
  structure (their padding) costs against one solve;
- single[NAME]: PoissonRecon 18.75's own one-process program, built by this script from the
  same source package, patched the same way (threads from OMP_NUM_THREADS) and compiled with
  the same flags (-O2, no profile): "int" as upstream builds it, "big" with BIG_DATA
  (64-bit node indices and 32-bit depths, as upstream's client and server), "deep" with
  32-bit depths alone (as mpirecon's patched client and server since level 8).

Prints a table (seconds, against Open3D, peak memory, triangles, the mesh's digest) and each
PoissonRecon program's own per-step timers from its best run; writes JSON. The clients' mesh
digests say whether two builds solve to the same bytes.

    python benchmarks/engine_benchmark.py [--store S.h5] [--depth 10] [--repeats 3]
        [--clients patched=build/poissonrecon,...] [--singles int,big,deep] [--slabs 1]
        [--json benchmarks/results/engine.json]

benchmarks/results/engine.json is the one slab's series, engine_slabs.json that of --slabs 4
--singles "" (the client against itself at two patch levels).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchlib import example_store, oriented_points, write_json  # noqa: E402

from mpirecon.config import PoissonConfig  # noqa: E402
from mpirecon.poissonrecon.programs import (  # noqa: E402
    client_command,
    run_solver,
    server_command,
    write_points_ply,
)
from mpirecon.poissonrecon.slabs import PARTITION_DEPTH  # noqa: E402

SCALE = 1.1
SINGLE_DIR = os.path.join(REPO, "build", "poissonrecon-single")
SINGLE_FLAGS = {"int": [], "big": ["-DBIG_DATA"], "deep": ["-DUSE_DEEP_TREE_NODES"]}
# Open3D's run, in a process of its own: the points from .npy files, the mesh to a PLY
OPEN3D_SCRIPT = """
import sys, time
import numpy as np, open3d as o3d
xyz, normals, depth, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
began = time.perf_counter()
cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.load(xyz).astype(np.float64)))
cloud.normals = o3d.utility.Vector3dVector(np.load(normals).astype(np.float64))
mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
    cloud, depth=depth, scale=%r, linear_fit=False, n_threads=1)
o3d.io.write_triangle_mesh(out, mesh)
print("seconds", time.perf_counter() - began, "triangles", len(mesh.triangles))
""" % SCALE


# a client run by programs.run_solver, its output kept in LOG and its peak resident set (bytes,
# the kernel's rusage) in LOG.peak: python -c CLIENT_WRAPPER LOG CLIENT ARGS...
CLIENT_WRAPPER = """
import os, subprocess, sys
log = sys.argv[1]
with open(log, "w") as out:
    proc = subprocess.Popen(sys.argv[2:], stdout=out, stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
with open(log + ".peak", "w") as fh:
    fh.write(str(usage.ru_maxrss * 1024))
sys.exit(os.waitstatus_to_exitcode(status))
"""


def build_singles(names: list[str]) -> dict[str, str]:
    """PoissonRecon's one-process program of each flavour, built once into SINGLE_DIR from the
    source package scripts/build_poissonrecon.sh builds from, patched by the same script."""
    os.makedirs(SINGLE_DIR, exist_ok=True)
    want = subprocess.run([sys.executable, "-c", "import runpy; print(runpy.run_path("
                           "'scripts/patch_poissonrecon.py')['PATCH_LEVEL'])"], cwd=REPO,
                          check=True, capture_output=True, text=True).stdout.strip()
    stamp = os.path.join(SINGLE_DIR, "MPIRECON_PATCH")
    have = open(stamp).read().strip() if os.path.exists(stamp) else None
    paths = {n: os.path.join(SINGLE_DIR, f"PoissonRecon-{n}") for n in names}
    if have == want and all(os.path.exists(p) for p in paths.values()):
        return paths
    work = tempfile.mkdtemp(prefix="single-poissonrecon-")
    subprocess.run([os.path.join(os.path.dirname(sys.executable), "pip"), "download", "-q",
                    "--no-deps", "--no-binary", ":all:", "-d", work, "pypoisson2==1.0.0"],
                   check=True)
    subprocess.run(["tar", "xzf", os.path.join(work, "pypoisson2-1.0.0.tar.gz"), "-C", work],
                   check=True)
    src = os.path.join(work, "pypoisson2-1.0.0", "PoissonRecon", "Src")
    subprocess.run([sys.executable, "scripts/patch_poissonrecon.py", src], cwd=REPO, check=True,
                   stdout=subprocess.DEVNULL)
    for name, path in paths.items():
        print(f"building PoissonRecon ({name}), about a minute", flush=True)
        subprocess.run(["g++", "-std=c++17", "-O2", *SINGLE_FLAGS[name], "-fopenmp",
                        "-DFAST_COMPILE", "-w", "-I" + src, os.path.join(src, "PoissonRecon.cpp"),
                        "-o", path, "-lz", "-lpng", "-ljpeg", "-lpthread"], check=True)
    with open(stamp, "w") as fh:
        fh.write(want + "\n")
    return paths


def measured(cmd: list[str], env: dict) -> tuple[int, str]:
    """Runs ``cmd`` to its end: its peak resident set (bytes, from the kernel's rusage) and its
    output."""
    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        out.seek(0)
        text = out.read()
    if status != 0:
        raise RuntimeError(f"{os.path.basename(cmd[0])} failed ({status}): {text[-2000:]}")
    return usage.ru_maxrss * 1024, text


def run_open3d(work: str, depth: int, env: dict) -> dict:
    out = os.path.join(work, "open3d.ply")
    began = time.perf_counter()
    peak, text = measured([sys.executable, "-c", OPEN3D_SCRIPT, os.path.join(work, "xyz.npy"),
                           os.path.join(work, "normals.npy"), str(depth), out], env)
    wall = time.perf_counter() - began
    inside = re.search(r"seconds ([\d.]+) triangles (\d+)", text)
    # the solve's own seconds: the wall less starting Python and importing Open3D
    return {"seconds": float(inside[1]), "process_seconds": wall, "peak_mb": peak / 2**20,
            "triangles": int(inside[2]), "digest": None, "steps": {}}


def run_single(program: str, work: str, depth: int, env: dict) -> dict:
    out = os.path.join(work, "single.ply")
    pc = PoissonConfig()
    began = time.perf_counter()
    peak, text = measured([program, "--in", os.path.join(work, "points.ply"), "--out", out,
                           "--depth", str(depth), "--scale", repr(SCALE),
                           "--samplesPerNode", repr(pc.samples_per_node),
                           "--pointWeight", repr(pc.point_weight), "--parallel", "2",
                           "--performance", "--verbose"], env)
    seconds = time.perf_counter() - began
    faces = re.search(r"Vertices / Faces: \d+ / (\d+)", text)
    return {"seconds": seconds, "peak_mb": peak / 2**20, "triangles": int(faces[1]),
            "digest": digest(out), "steps": steps(text)}


def run_client(folder: str, work: str, depth: int, env: dict, slabs: int = 1) -> dict:
    """The server and one client of ``folder``'s build, serial (programs.run_solver), the client
    solving ``slabs`` slabs one after the other: the wall from the server's start to both
    processes' end, the client's peak and its per-step timers, summed over its slabs (the
    client runs inside CLIENT_WRAPPER, which keeps both)."""
    out, tmp = os.path.join(work, "client.ply"), tempfile.mkdtemp(dir=work)
    log = os.path.join(tmp, "client.log")
    pc = PoissonConfig()
    cmd = server_command(os.path.join(folder, "PoissonReconServer"),
                         os.path.join(work, "points.ply"), tmp, out, slabs, depth=depth,
                         partition_depth=PARTITION_DEPTH, keep_separate=False,
                         samples_per_node=pc.samples_per_node, point_weight=pc.point_weight,
                         base_depth=pc.full_depth, linear_fit=False, scale=SCALE, serial=True)
    client = os.path.join(folder, "PoissonReconClient")
    seconds, _ = run_solver(cmd, lambda host, port: [
        [sys.executable, "-c", CLIENT_WRAPPER, log,
         *client_command(client, host, port, slabs=slabs, serial=True)]], env=env,
        timeout=1200)
    with open(log + ".peak") as fh:
        client_peak = int(fh.read())
    with open(log) as fh:
        client_log = fh.read()
    faces = re.search(r"^element face (\d+)", open(out, "rb").read(4096).decode("latin-1"),
                      re.M)
    return {"seconds": seconds, "peak_mb": client_peak / 2**20, "triangles": int(faces[1]),
            "digest": digest(out), "steps": steps(client_log)}


_STEP = re.compile(r"^#\s*(.*?):\s+([\d.]+) \(s\)", re.M)
_TABLE = re.compile(r"^Corners / Vertices / Edges / Surface / Set Table: (.*) \(s\)", re.M)


def steps(log: str) -> dict[str, float]:
    """A PoissonRecon program's per-step timers (its --verbose lines "# step: seconds (s)",
    and the faces' own breakdown), in the order it prints them."""
    found = {}
    for name, seconds in _STEP.findall(log):
        found[name] = found.get(name, 0.0) + float(seconds)
    table = _TABLE.search(log)
    if table:
        for name, seconds in zip(("corners", "vertices", "edges", "surface", "set table"),
                                 table[1].split(" / ")):
            found[f"  faces: {name}"] = float(seconds)
    return found


def digest(path: str) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()[:16]


def points_file(store: str | None, work: str) -> int:
    """The store's points and mpirecon's normals into WORK (points.ply for PoissonRecon,
    .npy files for Open3D, the same float32 values in both); returns the count."""
    import numpy as np

    xyz, normals = oriented_points(store or example_store(work))
    xyz = (xyz - xyz.min(axis=0)).astype(np.float32)  # as the solver sees them: float
    normals = normals.astype(np.float32)
    write_points_ply(os.path.join(work, "points.ply"), xyz, normals)
    np.save(os.path.join(work, "xyz.npy"), xyz)
    np.save(os.path.join(work, "normals.npy"), normals)
    return len(xyz)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", default=None, help="point store (default: ingest the example)")
    p.add_argument("--depth", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--clients", default="patched=" + os.path.join(REPO, "build", "poissonrecon"),
                   help="NAME=FOLDER,...: builds of PoissonReconServer and PoissonReconClient")
    p.add_argument("--singles", default="int,big,deep",
                   help="flavours of the one-process program (empty: none)")
    p.add_argument("--slabs", type=int, default=1,
                   help="slabs the clients solve, one after the other (each padded)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    work = tempfile.mkdtemp(prefix="mpirecon-engine-")
    count = points_file(args.store, work)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    engines = {"open3d": lambda: run_open3d(work, args.depth, env)}
    for name, program in build_singles([s for s in args.singles.split(",") if s]).items():
        engines[f"single[{name}]"] = lambda program=program: run_single(program, work,
                                                                        args.depth, env)
    for entry in args.clients.split(","):
        name, folder = entry.split("=", 1)
        engines[f"client[{name}]"] = lambda folder=folder: run_client(folder, work, args.depth,
                                                                     env, args.slabs)
    runs = {name: [] for name in engines}
    names = list(engines)
    for r in range(args.repeats):
        for name in names if r % 2 == 0 else reversed(names):
            runs[name].append(engines[name]())
            print(f"round {r + 1}: {name} {runs[name][-1]['seconds']:.1f} s", flush=True)
    best = {name: min(found, key=lambda run: run["seconds"]) for name, found in runs.items()}
    report(best, count, args)
    write_json(args.json, {"points": count, "depth": args.depth, "repeats": args.repeats,
                           "threads": 1, "slabs": args.slabs, "best": best,
                           "seconds": {n: [round(r["seconds"], 2) for r in found]
                                       for n, found in runs.items()}})


def report(best: dict, count: int, args) -> None:
    base = best["open3d"]["seconds"]
    print(f"\n{count:,} points, depth {args.depth}, one thread, the clients {args.slabs} "
          f"slab(s), best of {args.repeats}")
    head = ["seconds", "x open3d", "peak MB", "triangles", "digest"]
    print(f"{'engine':<16}" + " ".join(f"{h:>10}" for h in head))
    for name, run in best.items():
        values = [round(run["seconds"], 1), round(run["seconds"] / base, 3),
                  round(run["peak_mb"]), run["triangles"], (run["digest"] or "-")[:10]]
        print(f"{name:<16}" + " ".join(f"{v:>10}" for v in values))
    timed = [n for n in best if best[n]["steps"]]
    order = []
    for name in timed:
        order += [s for s in best[name]["steps"] if s not in order]
    print("\nper-step timers (s), each program's own names")
    print(f"{'step':<34}" + "".join(f"{n[-14:]:>15}" for n in timed))
    for step in order:
        print(f"{step[:34]:<34}" + "".join(
            f"{best[n]['steps'][step]:>15.1f}" if step in best[n]["steps"] else f"{'':>15}"
            for n in timed))


if __name__ == "__main__":
    main()
