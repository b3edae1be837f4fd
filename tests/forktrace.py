"""How processes were created, read from ``strace -f -ff -e trace=process`` (one file per
thread, PREFIX.TID): which processes forked (copied their address space) and which only
spawned (a clone with CLONE_VM | CLONE_VFORK, or vfork, whose child execs at once)."""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass, field

CALL = re.compile(r"^(clone3?|vfork|fork)\((.*)\)\s+=\s+(\d+)")
EXECVE = re.compile(r'^execve\("([^"]*)", \[(.*?)\]')


@dataclass
class Task:
    """One thread (or process leader) of the trace."""

    tid: int
    parent: int | None = None      # the thread that created it
    is_thread: bool = False        # made with CLONE_THREAD: a thread of its parent's process
    argv: list[str] = field(default_factory=list)  # its last successful execve
    first_call: str = ""           # the first process call it made (execve for a spawned child)
    creations: list[tuple[str, int, bool]] = field(default_factory=list)  # (call, child, copies)


def _copies_memory(call: str, args: str) -> bool:
    """True for a real fork: a new process that gets a copy of the parent's address space."""
    if call == "vfork":
        return False
    if call == "fork":
        return True
    return "CLONE_VM" not in args


def read_trace(prefix: str) -> dict[int, Task]:
    tasks: dict[int, Task] = {}
    for path in glob.glob(prefix + ".*"):
        tid = int(path.rsplit(".", 1)[1])
        task = tasks.setdefault(tid, Task(tid))
        with open(path, errors="replace") as fh:
            for line in fh:
                name = line.split("(", 1)[0]
                if not task.first_call and name in ("execve", "clone", "clone3", "fork", "vfork",
                                                    "exit", "exit_group"):
                    task.first_call = name
                found = CALL.match(line)
                if found:
                    call, args, child = found.group(1), found.group(2), int(found.group(3))
                    thread = "CLONE_THREAD" in args
                    kid = tasks.setdefault(child, Task(child))
                    kid.parent, kid.is_thread = tid, thread
                    if not thread:
                        task.creations.append((call, child, _copies_memory(call, args)))
                    continue
                ran = EXECVE.match(line)
                if ran and line.rstrip().endswith("= 0"):
                    task.argv = re.findall(r'"((?:[^"\\]|\\.)*)"', ran.group(2))
    return tasks


def process_of(tasks: dict[int, Task], tid: int) -> int:
    """The process (its leader's tid) a thread belongs to."""
    while tasks[tid].is_thread and tasks[tid].parent is not None:
        tid = tasks[tid].parent
    return tid


def processes_where(tasks: dict[int, Task], is_it) -> set[int]:
    """The processes whose program (argv of their exec) satisfies ``is_it``."""
    return {tid for tid, t in tasks.items() if not t.is_thread and t.argv and is_it(t.argv)}


def creations_by(tasks: dict[int, Task], leaders: set[int]):
    """Every (thread, call, child, copies memory) by which one of these processes (any of its
    threads) created a process."""
    for tid, task in tasks.items():
        if process_of(tasks, tid) in leaders:
            for call, child, copies in task.creations:
                yield tid, call, child, copies


def run_traced(cmd, prefix: str, **kwargs):
    """``cmd`` under strace, every thread followed, only process calls traced (with seccomp:
    the traced programs run at nearly full speed)."""
    import subprocess

    os.makedirs(os.path.dirname(prefix), exist_ok=True)
    return subprocess.run(["strace", "-f", "-ff", "-qq", "--seccomp-bpf", "-e",
                           "trace=process", "-s", "300", "-o", prefix, *cmd], **kwargs)
