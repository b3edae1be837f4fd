"""The distributed solver's own phases, from a client's log (it logs each step it takes for
the server as '[RECEIVE k] ...: S (s)', the wait for the server's message, then
'[PROCESS k] : S (s), ...', its work on it): laid end to end from the client's start, as
timeline spans ("solver: ..."). A client that solves several slabs (--multi) logs the same
steps once per slab. And the server's stages and steps, from its own log (server_phases)."""

from __future__ import annotations

import re

# the client's steps (PoissonRecon 18.75, PoissonRecon.client.inl): what each computes
PHASES = {1: "solver: points and normal field", 3: "solver: system (FEM constraints)",
          5: "solver: linear solve", 7: "solver: surface extraction"}
WAIT = "solver: waits for the server"
_STEP = re.compile(r"^\[(RECEIVE|PROCESS) (\d+)\][^:]*: ([\d.]+) \(s\)", re.M)


def client_phases(log: str, start: float) -> list[tuple[str, float, float]]:
    """(name, start, end) of the client's waits and work, from ``start`` (seconds on the
    run's clock when the client started). Steps it logs without a name here are "solver:
    step k"; the time before its first step and between steps it does not log is not
    counted."""
    spans, at = [], start
    for kind, step, seconds in _STEP.findall(log):
        seconds = float(seconds)
        if kind == "RECEIVE":
            name = WAIT
        else:
            name = PHASES.get(int(step), f"solver: step {step}")
        if seconds > 0:
            spans.append((name, at, at + seconds))
        at += seconds
    return spans


# what the client logs of each slab it solves (--verbose 2): its partition range, the points
# of its own partitions and of the padding it reads around them (4 partitions a side), the
# samples each made, and the octree's nodes once its system is set (phase 3)
_RANGE = re.compile(r"^Range\[(\d+)\]: \[ (\d+) , (\d+) \)", re.M)
_POINTS = re.compile(r"^Input Points / Padded Input Points / Samples / Padded Samples: "
                     r"(\d+) / (\d+) / (\d+) / (\d+)", re.M)
_NODES = re.compile(r"^All Nodes / Active Nodes / Ghost Nodes: (\d+) / (\d+) / (\d+)", re.M)
SLAB_FIGURES = ("points", "padding_points", "samples", "padding_samples", "nodes")


def client_slabs(log: str) -> list[dict]:
    """Per slab a client solved (in the order it logged them): its index, its partition range
    and SLAB_FIGURES, where the log has them (phase 1 logs every slab's range and points
    before phase 3 logs their nodes, in the same order)."""
    ranges, points, nodes = _RANGE.findall(log), _POINTS.findall(log), _NODES.findall(log)
    out = []
    for i, (slab, first, end) in enumerate(ranges):
        row = {"slab": int(slab), "partitions": [int(first), int(end)]}
        if i < len(points):
            row.update(zip(SLAB_FIGURES[:4], map(int, points[i])))
        if i < len(nodes):
            row["nodes"] = int(nodes[i][0])
        out.append(row)
    return out


# '[PROCESS k] : S (s), L (MB) / G (MB)': L is the client's resident set sampled through the
# step (its Profiler, every 10 ms), G its ru_maxrss, which a process started by a large
# parent inherits across exec; MB are 2^20 bytes
_PEAK = re.compile(r"^\[PROCESS (\d+)\][^:]*: [\d.]+ \(s\), ([\d.]+) \(MB\)", re.M)


def client_step_peaks(log: str) -> dict[str, int]:
    """The client's own peak memory (bytes) in each step it logged, over all its slabs, by the
    step's name (PHASES): where its peak comes from."""
    peaks: dict[str, int] = {}
    for step, mib in _PEAK.findall(log):
        name = PHASES.get(int(step), f"solver: step {step}")
        peaks[name] = max(peaks.get(name, 0), round(float(mib) * (1 << 20)))
    return peaks


# what the patched client says of its partition files (scripts/poissonrecon/
# MpireconPartitionFiles.inl, patch level 5): a line per slab's connection, and per merge
_PARTITIONED = re.compile(r"^mpirecon: partitioned \d+ points of connection \d+ into (\d+) files",
                          re.M)
_MERGED = re.compile(r"^mpirecon: merged partitions \[ \d+ , \d+ \) from (\d+) files", re.M)


def client_partition_files(log: str) -> tuple[int, int]:
    """The partition files the client's connections made, and those its merges read."""
    return (sum(int(n) for n in _PARTITIONED.findall(log)),
            sum(int(n) for n in _MERGED.findall(log)))


# what the server logs of its own steps (PoissonRecon 18.75, PoissonRecon.server.inl, with
# --verbose and --performance): per step k, '[RECEIVE k] N B: S (s)', its wait for every
# client's message (a barrier: the slowest client decides it), '[PROCESS k] : S (s), L (MB) /
# G (MB)', its own work on them (G: its peak so far), '[SEND k] N B: S (s)'; and per stage
# (the partition, the reconstruction, the merge) its wall time and the peaks so far. L is the
# server's resident set sampled through the step; G and the stages' peaks are ru_maxrss, which
# may carry what its process inherited when it started (client_step_peaks)
SERVER_STEPS = {0: "start", 2: "point weights", 4: "coarse solve", 6: "boundary trees"}
_SERVER_STEP = re.compile(r"^\[(RECEIVE|PROCESS|SEND) +(\d+)\] *([^:]*): ([\d.]+) \(s\)"
                          r"(?:, ([\d.]+) \(MB\) / ([\d.]+) \(MB\))?", re.M)
_STAGE = re.compile(r"^(Partition|Reconstruction|Merge) performance:\s*\n\s*Peak client memory: "
                    r"(\d+) \(MB\)\s*\n\s*Peak server memory: (\d+) \(MB\)\s*\n\s*Server Time: "
                    r"([\d.]+) \(s\)", re.M)
_SIZE = re.compile(r"([\d.]+)\s*(B|KiB|MiB|GiB)")
_UNITS = {"B": 1, "KiB": 1 << 10, "MiB": 1 << 20, "GiB": 1 << 30}


def server_phases(log: str) -> list[dict]:
    """The server's stages and steps in the order it logged them: each a dict of ``name``
    (e.g. "partition", "coarse solve: wait for the clients", "coarse solve", "merge"),
    ``seconds``, and where the log has them ``server_rss_bytes`` (its resident set at most
    in the step), ``server_peak_bytes`` (its peak so far), ``client_peak_bytes`` (the
    clients' largest, per stage) and ``bytes`` (sent or received). A stage's seconds include
    its steps'."""
    rows = []
    events = [(m.start(), "step", m) for m in _SERVER_STEP.finditer(log)]
    events += [(m.start(), "stage", m) for m in _STAGE.finditer(log)]
    for _, kind, m in sorted(events, key=lambda e: e[0]):
        if kind == "stage":
            rows.append({"name": m[1].lower(), "seconds": float(m[4]),
                         "client_peak_bytes": int(m[2]) << 20,
                         "server_peak_bytes": int(m[3]) << 20})
            continue
        what = SERVER_STEPS.get(int(m[2]), f"step {m[2]}")
        name = {"RECEIVE": f"{what}: wait for the clients", "PROCESS": what,
                "SEND": f"{what}: send"}[m[1]]
        row = {"name": name, "seconds": float(m[4])}
        if m[5]:
            row["server_rss_bytes"] = round(float(m[5]) * (1 << 20))
            row["server_peak_bytes"] = round(float(m[6]) * (1 << 20))
        size = _SIZE.search(m[3])
        if size:
            row["bytes"] = round(float(size[1]) * _UNITS[size[2]])
        rows.append(row)
    return rows
