#!/usr/bin/env bash
# Installs everything mpirecon needs, once; later runs find it in place and return in seconds.
#   1. system packages: Open MPI, parallel HDF5 (Debian/Ubuntu, when root; otherwise says what to install)
#   2. a virtual environment in .venv
#   3. mpi4py, parallel h5py (built from source against hdf5-openmpi), open3d, laspy, test tools
#   4. the solver's programs, and what the output tests run: the glTF validator, CesiumJS in
#      headless Chromium and loaders.gl (npm, Debian's chromium-headless-shell)
# Environment: PYTHON (interpreter for the venv, default python3), VENV (default .venv),
#              MPIRECON_SKIP_APT=1 to never touch system packages (cluster with modules).
set -euo pipefail

cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
STAMP="$VENV/.mpirecon-bootstrap-v1"

say() { echo "[bootstrap] $*"; }

# (the solver's programs: built, and with the patch level of scripts/patch_poissonrecon.py)
if [[ -f "$STAMP" && "$STAMP" -nt pyproject.toml && "$STAMP" -nt scripts/bootstrap.sh ]] \
        && command -v mpirun >/dev/null \
        && [[ ( -x build/poissonrecon/PoissonReconClient && -f build/poissonrecon/MPIRECON_PATCH \
                && build/poissonrecon/MPIRECON_PATCH -nt scripts/patch_poissonrecon.py \
                && build/poissonrecon/MPIRECON_PATCH -nt scripts/build_poissonrecon.sh ) \
              || "${MPIRECON_SKIP_APT:-0}" == 1 ]]; then
    exit 0  # everything installed by an earlier run
fi
command -v "$PYTHON" >/dev/null || { say "$PYTHON not found: install Python 3.9 or newer"; exit 1; }

# ---- 1. system packages ----------------------------------------------------------------------
# libusb and libgomp: open3d's shared library needs them to import.
APT_PACKAGES=(openmpi-bin libopenmpi-dev libhdf5-openmpi-dev pkg-config libusb-1.0-0 libgomp1)
need_apt=()
if command -v dpkg-query >/dev/null 2>&1; then
    for p in "${APT_PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need_apt+=("$p")
    done
    # h5py compiles: a C compiler and the headers of the interpreter we build for
    command -v gcc >/dev/null || need_apt+=(gcc)
    include=$("$PYTHON" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
    [[ -f "$include/Python.h" ]] || need_apt+=(python3-dev)
    "$PYTHON" -c 'import ensurepip, venv' 2>/dev/null || need_apt+=(python3-venv)
    # the fork-safety test traces the ranks' process calls (tests/test_fork_safety.py)
    command -v strace >/dev/null || need_apt+=(strace)
    # the glTF test runs Khronos' validator, which npm gives (tests/test_outputs.py)
    command -v node >/dev/null && command -v npm >/dev/null || need_apt+=(nodejs npm)
fi
if [[ ${#need_apt[@]} -gt 0 && "${MPIRECON_SKIP_APT:-0}" != 1 ]]; then
    if [[ $(id -u) -eq 0 ]]; then
        say "installing system packages: ${need_apt[*]}"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq >/tmp/mpirecon-apt.log 2>&1 || { cat /tmp/mpirecon-apt.log; exit 1; }
        apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >>/tmp/mpirecon-apt.log 2>&1 \
            || { tail -n 40 /tmp/mpirecon-apt.log; exit 1; }
    elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        say "installing system packages with sudo: ${need_apt[*]}"
        sudo apt-get update -qq
        sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
    else
        say "missing system packages: ${need_apt[*]}"
        say "install them with:  sudo apt-get install ${need_apt[*]}"
        say "or, on a cluster:    module load openmpi hdf5/parallel   and rerun with MPIRECON_SKIP_APT=1"
        exit 1
    fi
fi
# The 3D Tiles viewer test opens tilesets in CesiumJS in headless Chromium (tests/test_outputs.py).
# Debian ships it as chromium-headless-shell; where there is no such package (Ubuntu's chromium is a
# snap) that one test fails and everything else works: set MPIRECON_CHROMIUM to a Chromium binary.
if [[ -z "${MPIRECON_CHROMIUM:-}" ]] && ! command -v chromium-headless-shell >/dev/null \
        && [[ "${MPIRECON_SKIP_APT:-0}" != 1 && $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
    say "installing chromium-headless-shell for the 3D Tiles viewer test"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        chromium-headless-shell >>/tmp/mpirecon-apt.log 2>&1 \
        || { apt-get update -qq >>/tmp/mpirecon-apt.log 2>&1 && DEBIAN_FRONTEND=noninteractive \
             apt-get install -y -qq --no-install-recommends chromium-headless-shell \
             >>/tmp/mpirecon-apt.log 2>&1; } \
        || say "warning: no chromium-headless-shell package: the CesiumJS test will fail"
fi
command -v mpicc >/dev/null || { say "mpicc not found: install Open MPI (openmpi-bin libopenmpi-dev) or load its module"; exit 1; }

# ---- 2. virtual environment -----------------------------------------------------------------
if [[ ! -x "$VENV/bin/python" ]]; then
    say "creating virtual environment $VENV"
    "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"
"$PY" -m pip install -q --upgrade "pip>=23" >/dev/null

# ---- 3. Python packages ---------------------------------------------------------------------
# Build prerequisites first, then mpi4py from its wheel, then h5py against parallel HDF5 with
# --no-build-isolation: with isolation pip rebuilds mpi4py from source inside the build environment,
# which has been seen to take over 20 GB of memory.
"$PY" -m pip install -q "numpy>=1.26,<3" "Cython>=3" "pkgconfig>=1.5" "setuptools>=77" wheel "mpi4py>=4.0,<5"

if ! "$PY" -c 'import h5py, sys; sys.exit(0 if h5py.get_config().mpi else 1)' 2>/dev/null; then
    HDF5_PC="${HDF5_PKGCONFIG_NAME:-}"
    if [[ -z "$HDF5_PC" ]]; then
        if pkg-config --exists hdf5-openmpi 2>/dev/null; then HDF5_PC=hdf5-openmpi; fi
    fi
    say "building parallel h5py from source (about 4 minutes, once; pip caches the wheel)"
    "$PY" -m pip uninstall -q -y h5py >/dev/null 2>&1 || true
    if [[ -n "$HDF5_PC" ]]; then
        CC=mpicc HDF5_MPI=ON HDF5_PKGCONFIG_NAME="$HDF5_PC" \
            "$PY" -m pip install -q --no-build-isolation --no-binary=h5py "h5py>=3.10,<4"
    else
        # modules set HDF5_DIR (or HDF5_ROOT) instead of a pkg-config file
        CC=mpicc HDF5_MPI=ON HDF5_DIR="${HDF5_DIR:-${HDF5_ROOT:-}}" \
            "$PY" -m pip install -q --no-build-isolation --no-binary=h5py "h5py>=3.10,<4"
    fi
    "$PY" -c 'import h5py, sys; sys.exit(0 if h5py.get_config().mpi else 1)' \
        || { say "h5py was built without MPI; check that parallel HDF5 is installed"; exit 1; }
fi

say "installing mpirecon and its dependencies"
"$PY" -m pip install -q --no-build-isolation -e ".[test]"
"$PY" -c 'import open3d, laspy, lazrs, mpi4py, h5py' \
    || { say "an import failed after install"; exit 1; }
# the distributed Poisson solver's programs (--solver distributed): about 10 minutes, once
if ! VENV="$VENV" bash scripts/build_poissonrecon.sh; then
    if [[ "${MPIRECON_SKIP_APT:-0}" != 1 ]]; then
        say "building PoissonReconServer/PoissonReconClient failed"; exit 1
    fi
    say "warning: PoissonReconServer/PoissonReconClient not built (g++ with Boost, zlib, libpng"
    say "and libjpeg headers needed); --solver distributed is unavailable, the rest works"
fi
# the Khronos glTF validator the tests run on every .glb (tests/test_outputs.py)
VALIDATOR=build/gltf-validator
if command -v npm >/dev/null && [[ ! -f "$VALIDATOR/node_modules/gltf-validator/package.json" ]]; then
    say "installing the Khronos glTF validator (npm) for the tests"
    npm install --silent --no-audit --no-fund --prefix "$VALIDATOR" gltf-validator@2.0.0-dev.3.10 \
        >/tmp/mpirecon-npm.log 2>&1 \
        || { tail -n 20 /tmp/mpirecon-npm.log; say "warning: no glTF validator: its test will fail"; }
fi
# the 3D Tiles readers the viewer test opens tilesets in (tests/test_outputs.py): CesiumJS driven
# by puppeteer-core, and loaders.gl; versions locked in scripts/viewers/package-lock.json
READERS=build/tiles-readers
if command -v npm >/dev/null && ! cmp -s scripts/viewers/package-lock.json "$READERS/package-lock.json"; then
    say "installing the 3D Tiles readers (CesiumJS, loaders.gl; npm) for the tests"
    rm -rf "$READERS" && mkdir -p "$READERS"
    cp scripts/viewers/package.json scripts/viewers/package-lock.json "$READERS/"
    (cd "$READERS" && npm ci --silent --no-audit --no-fund) >/tmp/mpirecon-npm.log 2>&1 \
        || { tail -n 20 /tmp/mpirecon-npm.log; rm -f "$READERS/package-lock.json"
             say "warning: no 3D Tiles readers: the viewer test will fail"; }
fi
touch "$STAMP"
say "done: $("$PY" -c 'import mpi4py, h5py, open3d, numpy; print("mpi4py", mpi4py.__version__, "| h5py", h5py.__version__, "mpi", h5py.get_config().mpi, "| open3d", open3d.__version__, "| numpy", numpy.__version__)')"
