"""Full disks in the default solve (issue 23): the solve's directory or the output's directory
on a small file system (a tmpfs mounted for the run: needs root), the Montpellier block on 2
ranks, grid 2x2, depth 9. For each case the exit status, the seconds, what was left in both
directories and of the solver's processes, and the error line.

    sudo python benchmarks/disk_faults.py [--json benchmarks/results/disk_faults.json]

Not in CI: it mounts file systems. The fast faults (processes killed, stopped, SIGTERM) are
tests (tests/test_solver_faults.py); a file-size limit stands for a full output disk in
tests/test_hostile_inputs.py.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchlib import example_store, print_table, run_mpirecon, write_json  # noqa: E402

RUN = ["--grid", "2x2", "--depth", "9", "--threads", "1"]

# (case, size of the solve dir's tmpfs or None, of the output's tmpfs or None, solver)
CASES = [
    ("points file does not fit", "4m", None, "distributed"),
    ("solver's files do not fit", "40m", None, "distributed"),
    ("solver's files do not fit, auto", "40m", None, "auto"),
    ("output disk full", None, "8m", "auto"),
]


def mounted(size: str | None, folder: str):
    """A tmpfs of ``size`` on ``folder`` (None: the plain folder)."""
    os.makedirs(folder, exist_ok=True)
    if size:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", folder],
                       check=True)
    return folder


def unmount(size, folder):
    if size:
        subprocess.run(["umount", folder], check=True)


def solver_processes() -> int:
    return int(subprocess.run(["pgrep", "-c", "-f", "PoissonRecon(Server|Client)"],
                              capture_output=True, text=True).stdout.strip() or 0)


def error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("mpirecon: error:")]
    return lines[-1][len("mpirecon: error: "):] if lines else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the rows there too")
    args = parser.parse_args()
    if os.geteuid() != 0:
        sys.exit("disk_faults.py mounts tmpfs file systems: run it as root")
    work = tempfile.mkdtemp(prefix="mpirecon-disk-")
    store = example_store(work)
    reference = os.path.join(work, "open3d.ply")
    done = run_mpirecon(2, "reconstruct", store, "-o", reference, "--solver", "open3d", *RUN,
                        "-q", capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = []
    for name, solve_size, out_size, solver in CASES:
        solve_dir = mounted(solve_size, os.path.join(work, "solve"))
        out_dir = mounted(out_size, os.path.join(work, "out"))
        mesh = os.path.join(out_dir, "m.ply")
        started = time.monotonic()
        try:
            proc = run_mpirecon(2, "reconstruct", store, "-o", mesh, "--solver", solver,
                                "--solver-dir", solve_dir, *RUN, capture_output=True,
                                text=True, timeout=900)
            seconds = time.monotonic() - started
            time.sleep(1)
            same = (os.path.exists(mesh)
                    and open(mesh, "rb").read() == open(reference, "rb").read())
            rows.append([name, solver, proc.returncode, round(seconds, 1),
                         len(os.listdir(solve_dir)), len(os.listdir(out_dir)),
                         solver_processes(), same, error_line(proc.stderr)[:160]])
        finally:
            unmount(solve_size, solve_dir)
            unmount(out_size, out_dir)
        for folder in (solve_dir, out_dir):
            for entry in os.listdir(folder):
                os.remove(os.path.join(folder, entry))
    print_table(["case", "solver", "exit", "seconds", "solve dir left", "out dir left",
                 "solver procs left", "mesh = open3d's", "error"], rows)
    write_json(args.json, [dict(zip(["case", "solver", "exit", "seconds", "solve_dir_left",
                                     "out_dir_left", "solver_processes_left",
                                     "mesh_equals_open3d", "error"], r)) for r in rows])


if __name__ == "__main__":
    main()
