"""Soak run (issue 23): the demo's reconstruction run N times in a row on 2 ranks (the
Montpellier block, default solve, grid 2x2, depth 9, one thread per rank), each run measured
from outside: its wall time, the whole job's memory (PSS of every process, the solver's too)
and its largest process, the most files any of its processes held open, what it left behind
(in the output directory, the system's temporary directory, /dev/shm), and whether its mesh
is byte for byte the first run's.

    python benchmarks/soak.py [--runs 20] [--json benchmarks/results/soak.json]

Ends with one line: growth of memory and open files from the first runs to the last ones,
leftovers, identical meshes. Not in CI (minutes of runs).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchlib import JobMemory, example_store, print_table, run_measured, write_json  # noqa: E402

RUN = ["--grid", "2x2", "--depth", "9", "--threads", "1", "-q"]


class OpenFiles(JobMemory):
    """JobMemory's sampler, also counting each process's open descriptors (/proc/PID/fd)."""

    def __init__(self, root_pid: int):
        self.most_fds = 0
        super().__init__(root_pid, interval=0.5, pss=True)

    def _run(self) -> None:
        counter = threading.Thread(target=self._count, daemon=True)
        counter.start()
        super()._run()
        counter.join()

    def _count(self) -> None:
        while not self._stop.is_set():
            for pid in self._tree():
                if pid == self.root:
                    continue  # mpirun's own descriptors: not mpirecon's
                try:
                    self.most_fds = max(self.most_fds, len(os.listdir(f"/proc/{pid}/fd")))
                except OSError:
                    pass
            self._stop.wait(0.5)

    def stop(self) -> dict:
        return dict(super().stop(), most_open_files=self.most_fds)


def temporaries() -> set[str]:
    """What mpirecon or Open MPI may leave in the shared temporary places."""
    found = set()
    for folder in (tempfile.gettempdir(), "/dev/shm"):
        try:
            found |= {os.path.join(folder, n) for n in os.listdir(folder)
                      if "mpirecon" in n or n.startswith(("ompi.", "vader", "sm_segment"))}
        except OSError:
            pass
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--json", help="write the rows there too")
    args = parser.parse_args()
    work = tempfile.mkdtemp(prefix="soak-")
    store = example_store(work)
    out = os.path.join(work, "out")
    os.makedirs(out)
    mesh = os.path.join(out, "m.ply")
    first, rows = None, []
    for run in range(1, args.runs + 1):
        before = temporaries()
        proc, wall, memory = run_measured(2, "reconstruct", store, "-o", mesh, *RUN,
                                          sampler=OpenFiles)
        err = proc.stderr
        data = open(mesh, "rb").read() if proc.returncode == 0 else b""
        first = data if first is None else first
        left = sorted(set(os.listdir(out)) - {"m.ply"})
        new_temps = sorted(temporaries() - before)
        rows.append({"run": run, "exit": proc.returncode, "seconds": round(wall, 1),
                     "job_pss_mb": round(memory["job_peak_bytes"] / 1e6),
                     "largest_process_mb": round(memory["processes"][0]["peak_bytes"] / 1e6),
                     "most_open_files": memory["most_open_files"], "left_in_output": left,
                     "new_temporaries": new_temps, "same_mesh": data == first and bool(data),
                     "error": err.strip().splitlines()[-1][:120] if proc.returncode else ""})
        print(f"run {run}: {rows[-1]}", flush=True)
    print_table(["run", "exit", "seconds", "job PSS MB", "largest MB", "open files",
                 "left", "new temp", "same mesh"],
                [[r["run"], r["exit"], r["seconds"], r["job_pss_mb"], r["largest_process_mb"],
                  r["most_open_files"], len(r["left_in_output"]), len(r["new_temporaries"]),
                  r["same_mesh"]] for r in rows])
    k = max(1, len(rows) // 4)
    head, tail = rows[:k], rows[-k:]

    def growth(key):
        return (sum(r[key] for r in tail) / len(tail)) / (sum(r[key] for r in head) / len(head))

    print(f"first {k} runs -> last {k}: job memory x{growth('job_pss_mb'):.3f}, largest "
          f"process x{growth('largest_process_mb'):.3f}, open files "
          f"x{growth('most_open_files'):.3f}; runs that failed "
          f"{sum(r['exit'] != 0 for r in rows)}, that left files "
          f"{sum(bool(r['left_in_output'] or r['new_temporaries']) for r in rows)}, whose "
          f"mesh differs from the first {sum(not r['same_mesh'] for r in rows)}")
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
