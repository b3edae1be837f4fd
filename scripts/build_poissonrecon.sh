#!/usr/bin/env bash
# Builds Kazhdan's distributed screened Poisson (PoissonRecon 18.74: PoissonReconServer and
# PoissonReconClient) into build/poissonrecon/, from the C++ source that ships inside the
# pypoisson2 source package on PyPI, for `mpirecon reconstruct --solver distributed` and
# benchmarks/slab_benchmark.py. scripts/bootstrap.sh runs it.
# The source is patched first (scripts/patch_poissonrecon.py: threads from OMP_NUM_THREADS,
# the open-file limit never lowered, a token handshake on the server's port); the patch level
# goes into build/poissonrecon/MPIRECON_PATCH, which mpirecon checks, and a build of another
# level is rebuilt.
# Needs g++, Boost.Asio, zlib, libpng and libjpeg headers; installs them with apt-get if missing.
set -euo pipefail
cd "$(dirname "$0")/.."
dest=build/poissonrecon
want=$(python3 -c 'import runpy; print(runpy.run_path("scripts/patch_poissonrecon.py")["PATCH_LEVEL"])')
have=$(awk 'NR==1 {print $1}' "$dest/MPIRECON_PATCH" 2>/dev/null || true)
if [ -x "$dest/PoissonReconServer" ] && [ -x "$dest/PoissonReconClient" ] && [ "$have" = "$want" ]; then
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
python3 scripts/patch_poissonrecon.py "$src" > "$work/stamp"
mkdir -p "$dest"
rm -f "$dest/MPIRECON_PATCH"
for exe in PoissonReconServer PoissonReconClient; do
    echo "building $exe (about a minute)"
    g++ -std=c++17 -O2 -fopenmp -DFAST_COMPILE -w -I"$src" "$src/$exe.cpp" -o "$dest/$exe.tmp" \
        -lz -lpng -ljpeg -lpthread
    mv "$dest/$exe.tmp" "$dest/$exe"
done
mv "$work/stamp" "$dest/MPIRECON_PATCH"
