#!/usr/bin/env bash
# One mpirun over the whole Slurm allocation:   sbatch jobs/slurm/reconstruct.sbatch
# (STORE=... MESH=... sbatch --export=ALL ...). --ntasks is the ranks in all, --ntasks-per-node
# the ranks per node, --cpus-per-task the threads per rank (ranks per node x threads <= cores;
# ranks per node x the largest chunk's memory must fit the node: see jobs/README).
#SBATCH --job-name=mpirecon
#SBATCH --ntasks=32
#SBATCH --ntasks-per-node=8
#SBATCH --cpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --output=mpirecon.%j.out
#SBATCH --error=mpirecon.%j.err
set -euo pipefail
#   module load openmpi hdf5/parallel python
MPIRECON_HOME=${MPIRECON_HOME:-${SLURM_SUBMIT_DIR:-$(pwd)}}
STORE=${STORE:-$MPIRECON_HOME/out/montpellier.h5}
MESH=${MESH:-$MPIRECON_HOME/out/montpellier-slurm.ply}
GRID=${GRID:-4x4}
THREADS=${SLURM_CPUS_PER_TASK:-1}
RANKS=${SLURM_NTASKS:?run under Slurm (sbatch), or set SLURM_NTASKS}
export OMP_NUM_THREADS=$THREADS
# Open MPI: told to stop (the scheduler's SIGTERM), mpirun gives its ranks 1 s before SIGKILL;
# 8 s lets them stop the solver and remove their temporary files (the schedulers allow 10 s+)
export OMPI_MCA_odls_base_sigkill_timeout=${OMPI_MCA_odls_base_sigkill_timeout:-8}
exec ${MPIRUN:-mpirun} -n "$RANKS" --bind-to none "$MPIRECON_HOME/.venv/bin/python" -m mpirecon \
    reconstruct "$STORE" -o "$MESH" --grid "$GRID" --threads "$THREADS" \
    --report "${MESH%.*}-report.json" ${EXTRA_FLAGS:-}
