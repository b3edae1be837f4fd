"""Facts about this node and this process: its cores and memory, how many ranks share it, the
launcher's view of the job before MPI starts, and so the threads each rank may use."""

from __future__ import annotations

import math
import os
import resource
import sys


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity: a rank bound to one core gets 1)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS
        return os.cpu_count() or 1


def ranks_on_this_node(comm) -> int:
    """How many ranks of ``comm`` share this node. Collective."""
    from mpi4py import MPI

    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    try:
        return node.Get_size()
    finally:
        node.Free()


def threads_per_rank(requested: int | None, ranks_here: int) -> int:
    """Threads each rank gives Open3D, the kNN search and its solver processes: the user's
    number, or the node's cores divided among the ranks on this node (so ranks x threads <=
    cores), and never more than the cores this rank is bound to. The one rule: the command
    line sets OMP_NUM_THREADS with it before MPI starts (ranks_here from the launcher), the
    pipeline its threads once MPI has started (ranks_here counted on the node)."""
    if requested is not None:
        return requested
    return max(1, min(usable_cores(), (os.cpu_count() or 1) // ranks_here))


def node_memory_per_rank(ranks_on_node: int) -> float:
    """This node's physical memory shared by its ranks (inf where the system does not say)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return math.inf
    return total / max(1, ranks_on_node)


# What launchers say before MPI starts: Open MPI, MPICH/Hydra and Intel MPI, PMIx, Slurm's srun
WORLD_SIZE_VARIABLES = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "SLURM_NTASKS")
WORLD_RANK_VARIABLES = ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK", "SLURM_PROCID")
LOCAL_SIZE_VARIABLES = ("OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS", "PMIX_LOCAL_SIZE",
                        "SLURM_NTASKS_PER_NODE")


def _launcher_number(variables, default: int) -> int:
    for var in variables:
        try:
            return int(os.environ[var])
        except (KeyError, ValueError):
            continue
    return default


def launched_ranks() -> int:
    """World size as the launcher announces it, without initialising MPI (1 when none does)."""
    return _launcher_number(WORLD_SIZE_VARIABLES, 1)


def launched_rank() -> int:
    """This process's rank as the launcher announces it, without initialising MPI."""
    return _launcher_number(WORLD_RANK_VARIABLES, 0)


def launched_ranks_on_this_node() -> int:
    """How many ranks the launcher started on this node, before MPI starts (the world size
    where it does not say: never more threads than cores)."""
    return _launcher_number(LOCAL_SIZE_VARIABLES, launched_ranks())


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far. On Linux the high-water mark of its own
    memory (VmHWM): getrusage's ru_maxrss survives exec, so a process started by a big parent
    (pytest, a workflow manager) would report the parent's peak as its own."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux, bytes on macOS
    return int(peak if sys.platform == "darwin" else peak * 1024)
