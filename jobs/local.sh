#!/usr/bin/env bash
# Run a reconstruction on this machine.
#   jobs/local.sh STORE.h5 MESH.ply [extra reconstruct flags...]
# Environment: RANKS (default: number of cores), THREADS (per rank, default 1), GRID (default 2x2)
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
source "$here/scripts/mpi_env.sh"
store=$1; mesh=$2; shift 2
RANKS=${RANKS:-$(nproc)}
THREADS=${THREADS:-1}
GRID=${GRID:-2x2}
export OMP_NUM_THREADS=$THREADS
exec "${MPIRUN[@]}" -n "$RANKS" "$here/.venv/bin/python" -m mpirecon reconstruct "$store" \
    -o "$mesh" --grid "$GRID" --threads "$THREADS" --report "${mesh%.*}-report.json" "$@"
