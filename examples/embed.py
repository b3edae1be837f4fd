"""mpirecon inside another MPI program: half of the ranks mesh a point store on their own
sub-communicator while the other half keep doing their own work, then all meet again.

    mpirun -n 4 python examples/embed.py STORE.h5 OUT.ply

``reconstruct`` runs on whatever communicator it is given (it duplicates it, so its messages
never mix with the caller's), returns the report on every rank of that communicator, raises the
same MpireconError on all of them when the run fails, and never calls MPI.Finalize, Abort or
sys.exit, nor changes logging: the caller decides what to do.
"""

from __future__ import annotations

import sys

from mpi4py import MPI

from mpirecon import MpireconError, PoissonConfig, ReconstructionConfig, reconstruct


def main(store: str, output: str) -> int:
    world = MPI.COMM_WORLD
    meshers = world.rank < max(1, world.size // 2)
    sub = world.Split(0 if meshers else 1, world.rank)
    status = 0
    try:
        if meshers:
            config = ReconstructionConfig(grid=(2, 2), threads=1,
                                          poisson=PoissonConfig(depth=8))
            try:
                report = reconstruct(store, output, config, sub)
                if sub.rank == 0:
                    print(f"meshed {report['totals']['triangles']} triangles on {sub.size} "
                          f"ranks in {report['totals']['seconds']:.1f} s")
            except MpireconError as exc:  # the same error on every rank of `sub`
                if sub.rank == 0:
                    print(f"reconstruction failed: {exc}", file=sys.stderr)
                status = 1
        else:
            # the rest of the application, on its own communicator, meanwhile
            total = sub.allreduce(sub.rank, op=MPI.SUM)
            if sub.rank == 0:
                print(f"the other {sub.size} rank(s) computed {total} meanwhile")
    finally:
        sub.Free()
    return world.allreduce(status, op=MPI.MAX)  # everyone meets again


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1], sys.argv[2]))
