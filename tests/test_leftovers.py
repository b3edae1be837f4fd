"""What a run killed outright (SIGKILL) leaves is recognised by its name (host and pid of its
maker) and removed by the next run on that host; nothing of a live process or another host."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

from conftest import REPO

from mpirecon.atomic import remove_leftovers, temporary_dir, temporary_name


def made_by_a_process_that_is_gone(folder) -> tuple[str, str]:
    code = ("import sys\nfrom mpirecon.atomic import temporary_dir, temporary_name\n"
            "d = temporary_dir('solve', sys.argv[1])\nopen(d + '/client-0.log', 'w').write('x')\n"
            "f = temporary_name(sys.argv[1] + '/m.ply')\nopen(f, 'w').write('half')\n"
            "print(d, f)\n")
    out = subprocess.run([sys.executable, "-c", code, str(folder)], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout.split()
    return os.path.basename(out[0]), os.path.basename(out[1])


def test_only_a_dead_process_of_this_host_has_its_temporaries_removed(tmp_path):
    dead_dir, dead_file = made_by_a_process_that_is_gone(tmp_path)
    live_dir = os.path.basename(temporary_dir("held", str(tmp_path)))  # this process: alive
    live_file = os.path.basename(temporary_name(str(tmp_path / "m.ply")))
    open(tmp_path / live_file, "w").close()
    other = f"m.ply.tmp-not-{socket.gethostname()}-1"  # another host's: cannot be judged here
    (tmp_path / other).write_text("x")
    (tmp_path / ".mpirecon-solve-x").mkdir()  # not a name of ours
    (tmp_path / "m.ply").write_text("a finished mesh")
    removed = remove_leftovers(str(tmp_path))
    assert sorted(removed) == sorted([dead_dir, dead_file])
    assert sorted(os.listdir(tmp_path)) == sorted([live_dir, live_file, other,
                                                   ".mpirecon-solve-x", "m.ply"])
    assert remove_leftovers(str(tmp_path)) == []
