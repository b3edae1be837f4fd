# Sourced by the scripts: how mpirun is called here.
# Open MPI refuses root without these two variables; CI and containers run as root.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
# Small machines: allow more ranks than cores (tests use 3 ranks on 2 cores).
export OMPI_MCA_rmaps_base_oversubscribe=1
# --bind-to none: Open MPI binds each rank to one core by default for 2 ranks or fewer, which
# would squeeze a rank's threads onto a single core.
MPIRUN=(mpirun --bind-to none)
# Told to stop (Ctrl-C, SIGTERM), mpirun gives its ranks 1 s before SIGKILL; 8 s lets them stop
# the solver and remove their temporary files (docs/reliability.md)
export OMPI_MCA_odls_base_sigkill_timeout=${OMPI_MCA_odls_base_sigkill_timeout:-8}
