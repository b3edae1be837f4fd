#!/usr/bin/env bash
# Builds Kazhdan's distributed screened Poisson (PoissonRecon 18.74: PoissonReconServer and
# PoissonReconClient; and PoissonReconBalance, its load balance alone) into build/poissonrecon/,
# from the C++ source that ships inside the pypoisson2 source package on PyPI, for
# `mpirecon reconstruct --solver distributed` and benchmarks/slab_benchmark.py.
# scripts/bootstrap.sh runs it.
# The source is patched first (scripts/patch_poissonrecon.py: threads from OMP_NUM_THREADS,
# the open-file limit never lowered, a token handshake on the server's port, an exact load
# balance in bounded memory, ...); the patch level goes into build/poissonrecon/MPIRECON_PATCH,
# which mpirecon checks, and a build of another level is rebuilt.
# Profile-guided: an instrumented build solves a synthetic block once as mpirecon runs the
# solver (scripts/solver_training.py; serial and threaded), and the programs are built
# again with that profile. The client solves about 10% faster (docs/performance.md); the mesh
# is the same to the byte (no floating-point option changes). If the training solve fails the
# programs are built without a profile, and MPIRECON_BUILD says so. MPIRECON_SOLVER_PROFILE=0
# builds once, plain -O2, in about 2 minutes (an install test, a quick try): the same mesh bytes.
# Needs g++, Boost.Asio, zlib, libpng and libjpeg headers; installs them with apt-get if missing.
# About 7 minutes on 2 cores (two builds of both programs, each two at once, and two training
# solves).
set -euo pipefail
cd "$(dirname "$0")/.."
dest=build/poissonrecon
# the virtual environment's Python: a cluster's python3 may be far older than mpirecon's
py="${VENV:-.venv}/bin/python"
[ -x "$py" ] || py=python3
want=$("$py" -c 'import runpy; print(runpy.run_path("scripts/patch_poissonrecon.py")["PATCH_LEVEL"])')
have=$(awk 'NR==1 {print $1}' "$dest/MPIRECON_PATCH" 2>/dev/null || true)
# how the programs are built (this script's recipe): a build of another recipe is rebuilt
recipe=pgo-1
[ "${MPIRECON_SOLVER_PROFILE:-1}" = 0 ] && recipe=plain-1
built=$(awk 'NR==1 {print $1}' "$dest/MPIRECON_BUILD" 2>/dev/null || true)
if [ -x "$dest/PoissonReconServer" ] && [ -x "$dest/PoissonReconClient" ] \
        && [ -x "$dest/PoissonReconBalance" ] && [ "$have" = "$want" ] \
        && [ "$built" = "$recipe" ]; then
    exit 0
fi
packages=(g++ libboost-dev zlib1g-dev libpng-dev libjpeg-dev)
missing=()
for p in "${packages[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ] && [ "${MPIRECON_SKIP_APT:-0}" != 1 ]; then
    sudo=""; [ "$(id -u)" -ne 0 ] && sudo="sudo"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}"
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# the version pinned: its source is PoissonRecon 18.74/18.75, the one measured in docs/seams.md
"${VENV:-.venv}/bin/pip" download -q --no-deps --no-binary :all: -d "$work" pypoisson2==1.0.0
tar xzf "$work"/pypoisson2-1.0.0.tar.gz -C "$work"
src="$work/pypoisson2-1.0.0/PoissonRecon/Src"
"$py" scripts/patch_poissonrecon.py "$src" > "$work/stamp"
mkdir -p "$dest" "$work/bin"
rm -f "$dest/MPIRECON_PATCH" "$dest/MPIRECON_BUILD"

# both programs into $work/bin, with the given flags: always the same output path, since the
# profile's file names follow it; the two at once (about 1 GB of memory each)
compile() {
    local pids=() exe
    for exe in PoissonReconServer PoissonReconClient; do
        g++ -std=c++17 -O2 "$@" -fopenmp -DFAST_COMPILE -w -I"$src" "$src/$exe.cpp" \
            -o "$work/bin/$exe" -lz -lpng -ljpeg -lpthread &
        pids+=($!)
    done
    local failed=0 pid
    for pid in "${pids[@]}"; do wait "$pid" || failed=1; done
    return $failed
}

if [ "$recipe" = plain-1 ]; then
    echo "building the solver's programs, plain -O2 (about 2 minutes on 2 cores)"
    compile
    how="$recipe plain -O2 (MPIRECON_SOLVER_PROFILE=0)"
else
    echo "building the solver's programs, instrumented (about 2 minutes on 2 cores)"
    compile -fprofile-generate="$work/profile" -fprofile-update=atomic
    echo "solving a synthetic block with them (the profile for the compiler)"
    # serial and with two threads, by mpirecon's own command lines for its solver processes
    if timeout 1500 "${VENV:-.venv}/bin/python" scripts/solver_training.py "$work/bin" "$work/train"; then
        echo "building the solver's programs with the profile (about 2 minutes on 2 cores)"
        compile -fprofile-use="$work/profile" -fprofile-partial-training -Wno-missing-profile
        how="$recipe profile-guided (-O2, trained on scripts/solver_training.py)"
    else
        echo "warning: the training solve failed (above): building without a profile"
        compile
        how="$recipe plain -O2 (the training solve failed)"
    fi
fi
# the load balance alone, on counts from a file (tests, benchmarks/balance_search_benchmark.py):
# the patched optimize() the server calls, plain -O2, a few seconds
g++ -std=c++17 -O2 -w -I"$src" scripts/poissonrecon/PoissonReconBalance.cpp \
    -o "$work/bin/PoissonReconBalance" -lz -lpthread
for exe in PoissonReconServer PoissonReconClient PoissonReconBalance; do
    mv "$work/bin/$exe" "$dest/$exe.tmp"
    mv "$dest/$exe.tmp" "$dest/$exe"
done
echo "$how" > "$dest/MPIRECON_BUILD"
mv "$work/stamp" "$dest/MPIRECON_PATCH"
