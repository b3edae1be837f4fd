#!/usr/bin/env bash
# The merge after the chunk array (submitted with --dependency=afterok:ARRAY_ID by
# submit_array.sh; afterany: merge whatever finished, marked incomplete with the missing chunks).
#SBATCH --job-name=recon-merge
#SBATCH --ntasks=4
#SBATCH --ntasks-per-node=4
#SBATCH --cpus-per-task=1
#SBATCH --time=00:30:00
#SBATCH --output=recon-merge.%j.out
#SBATCH --error=recon-merge.%j.err
set -euo pipefail
#   module load openmpi hdf5/parallel python
MPIRECON_HOME=${MPIRECON_HOME:-${SLURM_SUBMIT_DIR:-$(pwd)}}
WORKDIR=${WORKDIR:-$MPIRECON_HOME/out/work}
MESH=${MESH:-$MPIRECON_HOME/out/montpellier-array.ply}
RANKS=${SLURM_NTASKS:?run under Slurm (sbatch), or set SLURM_NTASKS}
# Open MPI: told to stop (the scheduler's SIGTERM), mpirun gives its ranks 1 s before SIGKILL;
# 8 s lets them stop the solver and remove their temporary files (the schedulers allow 10 s+)
export OMPI_MCA_odls_base_sigkill_timeout=${OMPI_MCA_odls_base_sigkill_timeout:-8}
exec ${MPIRUN:-mpirun} -n "$RANKS" --bind-to none "$MPIRECON_HOME/.venv/bin/python" -m mpirecon \
    merge "$WORKDIR" -o "$MESH" --threads 1 --report "${MESH%.*}-report.json"
