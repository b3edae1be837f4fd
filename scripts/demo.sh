#!/usr/bin/env bash
# The main job on the bundled example: the six Montpellier LiDAR tiles (405,937 points) into
# one mesh on 2 MPI ranks. Outputs go to out/. Installs what is missing first.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
source scripts/mpi_env.sh
PY=.venv/bin/python
RANKS=${RANKS:-2}
GRID=${GRID:-2x2}
DEPTH=${DEPTH:-9}
mkdir -p out
echo "== reconstruct the tiles on $RANKS ranks, grid $GRID, depth $DEPTH -> out/montpellier.ply and"
echo "   3D Tiles (ingested first into the store out/montpellier.h5, which the next run reuses)"
"${MPIRUN[@]}" -n "$RANKS" "$PY" -m mpirecon reconstruct examples/data/montpellier/*.laz \
    --store out/montpellier.h5 -o out/montpellier.ply --grid "$GRID" --depth "$DEPTH" --report out/montpellier-report.json \
    --3dtiles out/montpellier-3dtiles --vertical-datum EPSG:5720  # the tiles' heights: NGF-IGN69
echo "== quality: distance from every input point to the mesh"
"$PY" -m mpirecon evaluate out/montpellier.ply out/montpellier.h5 --sample 405937 --grid "$GRID" \
    | tee out/montpellier-quality.json
echo "mesh: out/montpellier.ply   report: out/montpellier-report.json"
echo "3D Tiles: out/montpellier-3dtiles/tileset.json (in CesiumJS and loaders.gl, with pictures:"
echo "          $PY scripts/viewers/serve.py out/montpellier-3dtiles out/viewers)"
