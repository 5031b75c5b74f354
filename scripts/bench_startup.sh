#!/usr/bin/env bash
# Wall time of `oryon estimate` on the bundled example pair: this checkout against another source tree
# (default: the branch's base commit, unpacked with `git archive`), side by side in one hyperfine run.
#   scripts/bench_startup.sh [OLD_REF] [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
OLD_REF=${1:-main}
RUNS=${2:-5}
PY=${PYTHON:-.venv/bin/python}
OLD=$(mktemp -d)
trap 'rm -rf "$OLD"' EXIT
git archive "$OLD_REF" src | tar -x -C "$OLD"
E=src/oryon/assets/example
ARGS="estimate --anchor-rgb $E/anchor_rgb.png --anchor-depth $E/anchor_depth.png --anchor-intrinsics $E/anchor_camera.json \
--query-rgb $E/query_rgb.png --query-depth $E/query_depth.png --query-intrinsics $E/query_camera.json \
--prompt 'large black woman shoes'"
hyperfine --runs "$RUNS" --warmup 1 \
  -n "old ($OLD_REF)" "PYTHONPATH=$OLD/src $PY -m oryon.cli $ARGS --out $OLD/out" \
  -n "new (this checkout)" "PYTHONPATH=$PWD/src $PY -m oryon.cli $ARGS --out $OLD/out-new"
