"""What the benchmark scripts share: running mpirecon under mpirun, the example store and its
points with mpirecon's normals, a mesh compared with a reference near seam lines, and the
printed table with its JSON."""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE_TILES = sorted(glob.glob(os.path.join(REPO, "examples", "data", "montpellier",
                                              "*.laz")))
# a second real block, of another city and system (Eugene, Oregon; US survey feet)
AUTZEN_TILES = [os.path.join(REPO, "tests", "data", "autzen_trim.laz")]


def mpi_env() -> dict:
    """Open MPI as root, and more ranks than cores."""
    return dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                OMPI_MCA_rmaps_base_oversubscribe="1")


def run_mpirecon(ranks: int, *args: str, **kwargs) -> subprocess.CompletedProcess:
    """``mpirun -n RANKS python -m mpirecon ARGS``; keyword arguments go to subprocess.run."""
    cmd = ["mpirun", "-n", str(ranks), "--bind-to", "none", sys.executable, "-m", "mpirecon",
           *map(str, args)]
    return subprocess.run(cmd, env=mpi_env(), **kwargs)


def example_store(folder: str) -> str:
    """The six Montpellier tiles ingested into FOLDER/montpellier.h5."""
    sys.path.insert(0, REPO)
    from mpirecon.store.ingest import ingest

    store = os.path.join(folder, "montpellier.h5")
    ingest(EXAMPLE_TILES, store)
    return store


def oriented_points(store: str):
    """Every point of a store, and mpirecon's normals for them (PCA over the default
    neighbours, oriented to +z, on every core): (xyz, normals), as the solver benchmarks give
    them to PoissonRecon."""
    sys.path.insert(0, REPO)
    from mpirecon.config import NormalsConfig
    from mpirecon.geometry.grid import Box
    from mpirecon.store.format import read_meta
    from mpirecon.store.reader import StoreReader
    from mpirecon.surface.normals import estimate_normals, orient_towards_direction

    meta = read_meta(store)
    with StoreReader(meta) as reader:
        xyz = reader.read_box(Box(*meta.bbox_xy, True, True)).xyz
    return xyz, orient_towards_direction(estimate_normals(xyz, NormalsConfig().k,
                                                          workers=os.cpu_count() or 1))


def mesh_distances(mesh, reference, cell: float, digits: int = 3) -> dict:
    """Each mesh's vertices to the other's surface, both ways, in cells: the larger mean, 95th
    percentile and maximum of the two directions."""
    import numpy as np

    sys.path.insert(0, REPO)
    from mpirecon.geometry.distance import mesh_to_mesh

    d_ab = mesh_to_mesh(mesh, reference) / cell
    d_ba = mesh_to_mesh(reference, mesh) / cell
    return {"distance_mean_cells": round(float(max(d_ab.mean(), d_ba.mean())), digits),
            "distance_p95_cells": round(float(max(np.quantile(d_ab, 0.95),
                                                  np.quantile(d_ba, 0.95))), digits),
            "distance_max_cells": round(float(max(d_ab.max(), d_ba.max())), digits)}


def seam_comparison(mesh, reference, seams, cell: float) -> tuple[dict, dict, dict]:
    """``mesh`` against ``reference`` near the seam lines: both meshes' seam_figures, and the
    near-seam ratio with the distance between the two (both ways, the larger) in cells."""
    sys.path.insert(0, REPO)
    from mpirecon.merge.quality import seam_figures

    fig, ref = seam_figures(mesh, seams), seam_figures(reference, seams)
    distances = mesh_distances(mesh, reference, cell)
    compared = {
        "near_seam_ratio": round(fig["boundary_edges_near_seams"]
                                 / max(ref["boundary_edges_near_seams"], 1), 3),
        "distance_mean_cells": distances["distance_mean_cells"],
        "distance_p95_cells": distances["distance_p95_cells"],
    }
    return fig, ref, compared


def side_by_side(ways: dict, repeats: int) -> dict:
    """Best seconds of each of ``ways`` (name: function), run alternately; and their
    results (the last run's)."""
    seconds = {name: [] for name in ways}
    results = {}
    names = list(ways)
    for r in range(repeats):
        for name in names if r % 2 == 0 else reversed(names):
            began = time.perf_counter()
            results[name] = ways[name]()
            seconds[name].append(time.perf_counter() - began)
    return {"seconds": {n: min(s) for n, s in seconds.items()}, "results": results}


def print_table(head: list[str], rows: list[list]) -> None:
    """Right-aligned columns of ten."""
    print(" ".join(f"{h:>10}" for h in head))
    for values in rows:
        print(" ".join(f"{v:>10}" for v in values))


def write_json(path: str | None, rows) -> None:
    if path:
        with open(path, "w") as fh:
            json.dump(rows, fh, indent=2)


class JobMemory:
    """The memory of a job's whole process tree (mpirun, its ranks, their solver processes),
    sampled every ``interval`` seconds from /proc: the largest sum of resident sets seen at
    once (a lower bound of the true peak, between samples; with ``pss`` of proportional set
    sizes, which count a page that processes share once in all), and each process's own
    largest VmHWM, by command name."""

    def __init__(self, root_pid: int, interval: float = 0.5, pss: bool = False):
        import threading

        self.root, self.interval, self.pss = root_pid, interval, pss
        self.peak_total = 0
        self.processes: dict[int, tuple[str, int]] = {}   # pid -> (name, VmHWM bytes)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join()
        return {"job_peak_bytes": self.peak_total,
                "processes": sorted(({"pid": pid, "name": name, "peak_bytes": peak}
                                     for pid, (name, peak) in self.processes.items()),
                                    key=lambda p: -p["peak_bytes"])}

    def _tree(self) -> list[int]:
        children: dict[int, list[int]] = {}
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
        tree, todo = [], [self.root]
        while todo:
            pid = todo.pop()
            tree.append(pid)
            todo.extend(children.get(pid, []))
        return tree

    def _run(self) -> None:
        while not self._stop.is_set():
            total = 0
            for pid in self._tree():
                fields = {}
                try:
                    with open(f"/proc/{pid}/status") as fh:
                        for line in fh:
                            key, _, value = line.partition(":")
                            fields[key] = value.split()
                except OSError:
                    continue
                if "VmRSS" not in fields:
                    continue
                total += (_pss(pid) if self.pss else int(fields["VmRSS"][0])) * 1024
                name = fields.get("Name", ["?"])[0]
                peak = int(fields["VmHWM"][0]) * 1024
                self.processes[pid] = (name, max(peak, self.processes.get(pid, ("", 0))[1]))
            self.peak_total = max(self.peak_total, total)
            self._stop.wait(self.interval)


def _pss(pid: int) -> int:
    """A process's proportional set size in kB (0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_measured(ranks: int, *args: str, sampler=JobMemory
                 ) -> tuple[subprocess.CompletedProcess, float, dict]:
    """``mpirun -n RANKS python -m mpirecon ARGS`` with its process tree followed by
    ``sampler(pid)`` (JobMemory or a subclass): (the finished process, wall seconds, the
    sampler's figures)."""
    cmd = ["mpirun", "-n", str(ranks), "--bind-to", "none", sys.executable, "-m", "mpirecon",
           *map(str, args)]
    began = time.perf_counter()
    proc = subprocess.Popen(cmd, env=mpi_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    memory = sampler(proc.pid)
    out, err = proc.communicate()
    wall = time.perf_counter() - began
    figures = memory.stop()
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), wall, figures
