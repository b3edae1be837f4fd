#!/usr/bin/env bash
# Independent chunk jobs: one Slurm array task per chunk, each one process with its own logs;
# then jobs/slurm/merge.sbatch merges what they kept. Submit both with the dependency:
#   jobs/slurm/submit_array.sh      (sbatch --parsable chunks, then --dependency=afterok:ID)
# The array's size must be the grid's chunk count (here 6x6 = 36), divided by CHUNKS_PER_TASK.
# Task i (SLURM_ARRAY_TASK_ID, from 1) takes chunks (i-1) x CHUNKS_PER_TASK ... i x PER_TASK - 1.
#SBATCH --job-name=recon
#SBATCH --array=1-36
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --time=01:00:00
#SBATCH --output=recon.%A.%a.out
#SBATCH --error=recon.%A.%a.err
set -euo pipefail
#   module load openmpi hdf5/parallel python
MPIRECON_HOME=${MPIRECON_HOME:-${SLURM_SUBMIT_DIR:-$(pwd)}}
STORE=${STORE:-$MPIRECON_HOME/out/montpellier.h5}
WORKDIR=${WORKDIR:-$MPIRECON_HOME/out/work}
GRID=${GRID:-6x6}
THREADS=${SLURM_CPUS_PER_TASK:-1}
PER_TASK=${CHUNKS_PER_TASK:-1}
INDEX=${SLURM_ARRAY_TASK_ID:?run as a Slurm job array (sbatch), or set SLURM_ARRAY_TASK_ID}
FIRST=$(( (INDEX - 1) * PER_TASK ))
CHUNKS=$(seq -s, "$FIRST" $(( FIRST + PER_TASK - 1 )))
export OMP_NUM_THREADS=$THREADS
exec "$MPIRECON_HOME/.venv/bin/python" -m mpirecon reconstruct "$STORE" --grid "$GRID" \
    --chunks "$CHUNKS" --workdir "$WORKDIR" --resume --threads "$THREADS" ${EXTRA_FLAGS:-}
