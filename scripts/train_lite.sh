#!/usr/bin/env bash
# Reproduce the shipped lite checkpoint (src/oryon/checkpoints/oryon-lite.safetensors) on a 2-core CPU
# (about 15 min of rendering, 25 min of encoding and 50 min of training). Each step resumes where it
# stopped when run again.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/train-lite}
# 119 tabletop training objects + 503 miniatures of the other catalog models (test objects unchanged)
.venv/bin/oryon synth data/train-all --split train --pairs 2000 --seed 1 --objects all
# defaults: one recoloured + jittered copy per pair, 12x12-cell crops except in the last 2 epochs
.venv/bin/oryon train data/train-all --preset lite --out "$OUT" --epochs 6 \
  --set batch_size=8 --set optim.lr=3e-4 --set seed=0 --set augment.full_epochs=2
mkdir -p src/oryon/checkpoints
cp "$OUT/oryon-lite.safetensors" src/oryon/checkpoints/oryon-lite.safetensors
