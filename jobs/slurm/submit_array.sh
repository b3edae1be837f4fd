#!/usr/bin/env bash
# Submit the chunk array and the merge that waits for it (Slurm):
#   STORE=... WORKDIR=... GRID=6x6 MESH=... jobs/slurm/submit_array.sh
# DEPENDENCY=afterany merges whatever finished instead of waiting for every task to succeed.
# ARRAY=1-16 sets the array's indices (default: chunks.sbatch's --array, for a 6x6 grid);
# MERGE_TASKS=N the merge's ranks (default: merge.sbatch's, all on one node).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
chunk_opts=() merge_opts=()
[[ -n "${ARRAY:-}" ]] && chunk_opts+=(--array="$ARRAY")
[[ -n "${MERGE_TASKS:-}" ]] && merge_opts+=(--ntasks="$MERGE_TASKS" --ntasks-per-node="$MERGE_TASKS")
array=$(sbatch --parsable --export=ALL "${chunk_opts[@]}" "$here/chunks.sbatch")
sbatch --export=ALL "${merge_opts[@]}" --dependency="${DEPENDENCY:-afterok}:${array%%;*}" \
    "$here/merge.sbatch"
