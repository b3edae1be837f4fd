#!/usr/bin/env bash
# Submit the chunk array and the merge that waits for it (Slurm):
#   STORE=... WORKDIR=... GRID=6x6 MESH=... jobs/slurm/submit_array.sh
# DEPENDENCY=afterany merges whatever finished instead of waiting for every task to succeed.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
array=$(sbatch --parsable --export=ALL "$here/chunks.sbatch")
sbatch --export=ALL --dependency="${DEPENDENCY:-afterok}:${array%%;*}" "$here/merge.sbatch"
