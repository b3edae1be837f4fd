#!/usr/bin/env bash
# The whole test suite: MPI tests under mpirun with 2 and 3 ranks, then the serial tests
# (which also launch mpirun -n 1 and -n 2 for the end-to-end and bad-input tests).
# Installs what is missing first (scripts/bootstrap.sh). This is the CI command.
#   bash scripts/test.sh --quick   the same without the tests marked slow (end-to-end runs of
#                                  tens of seconds each) and with the MPI tests on 2 ranks only
# Other arguments go to the serial pytest run (e.g. -k seams).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
source scripts/mpi_env.sh
PY=.venv/bin/python
# the Node.js bootstrap put in the venv where the system's is too old (the output tests call node)
[[ -x .venv/bin/node ]] && export PATH="$PWD/.venv/bin:$PATH"
quick=0
if [[ "${1:-}" == "--quick" ]]; then quick=1; shift; fi
logdir=$(mktemp -d)
trap 'rm -rf "$logdir"' EXIT

run_mpi_tests() {
    local n=$1
    echo "== MPI tests on $n ranks"
    # --timeout: mpirun kills the job if a collective hangs; pytest-timeout fails one test first
    if ! timeout 900 "${MPIRUN[@]}" --timeout 840 -n "$n" scripts/rank0_output.sh "$logdir" \
            "$PY" -m pytest --with-mpi -m mpi -p no:cacheprovider -q tests/mpi; then
        for f in "$logdir"/rank*.log; do echo "---- $f"; tail -n 60 "$f"; done
        return 1
    fi
}
run_mpi_tests 2
if [[ $quick == 1 ]]; then
    echo "== serial tests, quick: not the slow ones"
    "$PY" -m pytest -q --ignore=tests/mpi -m "not slow" tests "$@"
    exit
fi
run_mpi_tests 3
echo "== serial tests (these start mpirun themselves where they need it)"
"$PY" -m pytest -q --ignore=tests/mpi tests "$@"
