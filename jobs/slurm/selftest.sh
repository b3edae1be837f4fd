#!/usr/bin/env bash
# The project's Slurm job scripts under a real Slurm on this machine (issue 23): installs
# Debian's slurm-wlm and munge, starts munged, a one-node slurmctld and slurmd (their
# configuration and state in a folder of their own, ports 16817/16818), and submits the job
# scripts unchanged (sbatch options on the command line only size them to this machine):
#   1. reconstruct.sbatch on 2 tasks: its mesh equals the same run's without Slurm;
#   2. submit_array.sh: the chunk array (ARRAY=1-4 for the 2x2 grid) and the merge that
#      depends on it (MERGE_TASKS=2): its mesh equals the same chunks and merge without Slurm;
#   3. reconstruct.sbatch past its time limit (--time=1; Slurm's SIGTERM, then SIGKILL after
#      KillWait=10 s): state TIMEOUT, no solver process, no temporary directory, no mesh;
#   4. the same with --workdir (four copies of the block, grid 4x4, one task), then
#      resubmitted with --resume on 2 tasks: it finishes, reusing the chunks the killed job
#      kept;
#   5. scancel of a running reconstruct.sbatch mid-solve: CANCELLED, and the same checks as 3.
# Prints one line per check (PASS/FAIL) and exits non-zero when one fails. Root, Debian or
# Ubuntu; not part of CI (it installs packages and starts daemons). Stops the daemons it
# started at the end (KEEP_SLURM=1 leaves them running).
#   bash jobs/slurm/selftest.sh
set -uo pipefail
cd "$(dirname "$0")/../.."
REPO=$(pwd)
[[ $(id -u) -eq 0 ]] || { echo "selftest.sh installs and starts Slurm: run it as root"; exit 2; }
bash scripts/bootstrap.sh || exit 1
source scripts/mpi_env.sh
PY="$REPO/.venv/bin/python"
W=${SELFTEST_DIR:-$(mktemp -d /tmp/mpirecon-slurm-XXXXXX)}
mkdir -p "$W"
failures=0
say() { echo "[selftest] $*"; }
check() {  # check NAME CONDITION...: PASS or FAIL
    local name=$1; shift
    if "$@"; then echo "PASS  $name"; else echo "FAIL  $name"; failures=$((failures + 1)); fi
}

# ---- Slurm and munge ---------------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge"
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive \
        apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null || exit 1
fi
mkdir -p /run/munge /var/log/munge /var/lib/munge
chown -R munge:munge /run/munge /var/log/munge /var/lib/munge /etc/munge
if ! munge -n >/dev/null 2>&1; then
    runuser -u munge -- munged || { say "munged does not start"; exit 1; }
fi
host=$(hostname)
export SLURM_CONF="$W/slurm/slurm.conf"
mkdir -p "$W/slurm/state" "$W/slurm/spool" "$W/slurm/log"
cat > "$SLURM_CONF" <<EOF
ClusterName=mpirecon-selftest
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
StateSaveLocation=$W/slurm/state
SlurmdSpoolDir=$W/slurm/spool
SlurmctldPidFile=$W/slurm/slurmctld.pid
SlurmdPidFile=$W/slurm/slurmd.pid
SlurmctldLogFile=$W/slurm/log/slurmctld.log
SlurmdLogFile=$W/slurm/log/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
KillWait=10
OverTimeLimit=0
MinJobAge=600
JobAcctGatherType=jobacct_gather/none
NodeName=$host CPUs=$(nproc) RealMemory=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1100 )) State=UNKNOWN
PartitionName=selftest Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
stop_slurm() {
    [[ "${KEEP_SLURM:-0}" == 1 ]] && return
    for d in slurmd slurmctld; do
        [[ -f "$W/slurm/$d.pid" ]] && kill "$(cat "$W/slurm/$d.pid")" 2>/dev/null
    done
}
trap stop_slurm EXIT
slurmctld -f "$SLURM_CONF" && slurmd -f "$SLURM_CONF" || { say "Slurm does not start"; exit 1; }
for _ in $(seq 60); do
    sinfo -h -o %T 2>/dev/null | grep -q idle && break
    sleep 1
done
sinfo -h -o %T | grep -q idle || { say "the node is not idle: $(sinfo)"; exit 1; }
say "Slurm up: $(sinfo -h -o '%P %D %T %N')"

# ---- helpers -----------------------------------------------------------------------------
job_state() { scontrol show job "$1" 2>/dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p'; }
wait_job() {  # until the job has ended; prints its state
    local s
    for _ in $(seq 900); do
        s=$(job_state "$1")
        case "$s" in PENDING|RUNNING|CONFIGURING|COMPLETING|SUSPENDED|"") sleep 1 ;; *) break ;; esac
    done
    echo "$s"
}
solver_left() {  # true when no solver process runs in a folder of this selftest
    local pid
    for pid in $(pgrep -f "PoissonRecon(Server|Client)"); do
        [[ "$(readlink "/proc/$pid/cwd")" == "$W"* ]] && return 1
    done
    return 0
}
no_temporaries() { ! ls -A "$1" | grep -qE '^\.mpirecon-|\.tmp-'; }
wait_for_solve() {  # until a solver client of the job runs
    for _ in $(seq 300); do pgrep -f PoissonReconClient >/dev/null && return 0; sleep 0.5; done
    return 1
}
export OMPI_ALLOW_RUN_AS_ROOT OMPI_ALLOW_RUN_AS_ROOT_CONFIRM MPIRECON_HOME="$REPO"
SIZE=(--ntasks=2 --ntasks-per-node=2 --cpus-per-task=1)

say "the example block into $W/montpellier.h5; the runs without Slurm"
"$PY" -m mpirecon ingest examples/data/montpellier/*.laz -o "$W/montpellier.h5" -q || exit 1
"${MPIRUN[@]}" -n 2 "$PY" -m mpirecon reconstruct "$W/montpellier.h5" -o "$W/plain.ply" \
    --grid 2x2 --depth 9 --threads 1 -q || exit 1
for c in 0 1 2 3; do
    "$PY" -m mpirecon reconstruct "$W/montpellier.h5" --grid 2x2 --chunks "$c" \
        --workdir "$W/plain-work" --resume --threads 1 --depth 9 -q || exit 1
done
"${MPIRUN[@]}" -n 2 "$PY" -m mpirecon merge "$W/plain-work" -o "$W/plain-array.ply" \
    --threads 1 -q || exit 1

# ---- 1. one job on 2 tasks ---------------------------------------------------------------
mkdir -p "$W/one"
id=$(cd "$W/one" && STORE="$W/montpellier.h5" MESH="$W/one/m.ply" GRID=2x2 \
     EXTRA_FLAGS="--depth 9" sbatch --parsable --export=ALL "${SIZE[@]}" \
     "$REPO/jobs/slurm/reconstruct.sbatch")
state=$(wait_job "$id")
check "reconstruct.sbatch on 2 tasks: $state" test "$state" = COMPLETED
check "its mesh is the one without Slurm, byte for byte" cmp -s "$W/one/m.ply" "$W/plain.ply"

# ---- 2. the chunk array and the merge after it -------------------------------------------
mkdir -p "$W/array"
ids=$(cd "$W/array" && ARRAY=1-4 MERGE_TASKS=2 STORE="$W/montpellier.h5" \
      WORKDIR="$W/array/work" GRID=2x2 MESH="$W/array/m.ply" EXTRA_FLAGS="--depth 9" \
      bash "$REPO/jobs/slurm/submit_array.sh")
merge_id=$(echo "$ids" | tail -n 1 | awk '{print $NF}')
state=$(wait_job "$merge_id")
check "chunk array, then the merge after it: $state" test "$state" = COMPLETED
check "the merged mesh is the one without Slurm" cmp -s "$W/array/m.ply" "$W/plain-array.ply"

# ---- 3. past the time limit --------------------------------------------------------------
mkdir -p "$W/late"
id=$(cd "$W/late" && STORE="$W/montpellier.h5" MESH="$W/late/m.ply" GRID=2x2 \
     EXTRA_FLAGS="--depth 12" sbatch --parsable --export=ALL "${SIZE[@]}" --time=1 \
     "$REPO/jobs/slurm/reconstruct.sbatch")
started=$(date +%s)
state=$(wait_job "$id")
sleep 5  # the batch step's processes are gone a moment after its state changes
check "past --time=1: $state after $(( $(date +%s) - started )) s" test "$state" = TIMEOUT
check "no solver process left" solver_left
check "no temporary directory or file left" no_temporaries "$W/late"
check "no mesh" test ! -e "$W/late/m.ply"
grep -h "stopped by SIGTERM" "$W/late"/mpirecon.*.err | head -n 2

# ---- 4. with --workdir, then --resume ----------------------------------------------------
# four copies of the block (benchmarks/ingest_benchmark.make_input), 16 chunks on one task: it
# takes minutes, so the limit falls in the middle of its chunks
mkdir -p "$W/resume/tiles"
"$PY" -c 'import sys; sys.path.insert(0, "benchmarks")
from ingest_benchmark import make_input
print("\n".join(make_input(sys.argv[1], 4, 2)[0]))' "$W/resume/tiles" > "$W/resume/tiles.txt"
"$PY" -m mpirecon ingest $(cat "$W/resume/tiles.txt") -o "$W/resume/city.h5" -q || exit 1
id=$(cd "$W/resume" && STORE="$W/resume/city.h5" MESH="$W/resume/m.ply" GRID=4x4 \
     EXTRA_FLAGS="--depth 9 --workdir $W/resume/work" sbatch --parsable --export=ALL \
     --ntasks=1 --ntasks-per-node=1 --cpus-per-task=1 --time=1 \
     "$REPO/jobs/slurm/reconstruct.sbatch")
state=$(wait_job "$id")
kept=$(ls "$W/resume/work/chunks" 2>/dev/null | grep -c '\.json$')
check "with --workdir past --time=1 (1 task): $state, $kept of 16 chunks kept" \
    test "$state" = TIMEOUT -a "$kept" -lt 16
id=$(cd "$W/resume" && STORE="$W/resume/city.h5" MESH="$W/resume/m.ply" GRID=4x4 \
     EXTRA_FLAGS="--depth 9 --workdir $W/resume/work --resume" sbatch --parsable \
     --export=ALL "${SIZE[@]}" "$REPO/jobs/slurm/reconstruct.sbatch")
state=$(wait_job "$id")
check "resubmitted with --resume (2 tasks): $state" test "$state" = COMPLETED
reused=$("$PY" -c 'import json, sys
print(sum(c["reused"] for c in json.load(open(sys.argv[1]))["chunks"]))' "$W/resume/m-report.json")
check "it reused the $reused chunks kept" test "$reused" -eq "$kept" -a "$reused" -gt 0
check "no temporary directory or file left" no_temporaries "$W/resume"

# ---- 5. scancel mid-solve ----------------------------------------------------------------
mkdir -p "$W/cancel"
id=$(cd "$W/cancel" && STORE="$W/montpellier.h5" MESH="$W/cancel/m.ply" GRID=2x2 \
     EXTRA_FLAGS="--depth 10" sbatch --parsable --export=ALL "${SIZE[@]}" \
     "$REPO/jobs/slurm/reconstruct.sbatch")
wait_for_solve && sleep 2
scancel "$id"
state=$(wait_job "$id")
sleep 5
check "scancel mid-solve: $state" test "$state" = CANCELLED
check "no solver process left" solver_left
check "no temporary directory or file left" no_temporaries "$W/cancel"
check "no mesh" test ! -e "$W/cancel/m.ply"
grep -h "stopped by SIGTERM" "$W/cancel"/mpirecon.*.err | head -n 2

say "$failures check(s) failed; the jobs' files are in $W"
[[ $failures -eq 0 ]]
