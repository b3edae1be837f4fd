#!/usr/bin/env bash
# mpirun -n N scripts/rank0_output.sh LOGDIR CMD...: rank 0 prints to the terminal, the other
# ranks to LOGDIR/rank<N>.log (shown by the caller when the run fails).
logdir=$1; shift
rank=${OMPI_COMM_WORLD_RANK:-${PMI_RANK:-0}}
if [[ "$rank" == 0 ]]; then exec "$@"; fi
exec "$@" >"$logdir/rank$rank.log" 2>&1
