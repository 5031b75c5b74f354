#!/usr/bin/env bash
# Reproduce the shipped lite checkpoint (src/oryon/checkpoints/oryon-lite.safetensors) on a 2-core CPU, in
# two stages. Stage 1 (about 15 min of rendering, 25 of encoding, 50 of training): 6 epochs from scratch on
# tabletop scenes with miniatures. Stage 2 (about 14 min of rendering, 22 of encoding, 33 of training):
# 4 epochs from stage 1's weights on scenes that add same-category distractors and ShapeNet6D-like
# floating objects. Each step resumes where it stopped when run again.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/train-lite}
O=.venv/bin/oryon
# stage 1: 119 tabletop training objects + 503 miniatures of the other catalog models (test objects unchanged);
# one recoloured + jittered copy per pair, 12x12-cell crops except in the last 2 epochs
$O synth data/train-all --split train --pairs 2000 --seed 1 --objects all
$O train data/train-all --preset lite --out "$OUT" --epochs 6 \
  --set batch_size=8 --set optim.lr=3e-4 --set seed=0 --set augment.full_epochs=2
# stage 2: half the scenes add a same-category sibling of two of their objects, 30 % float over random backdrops
$O synth data/train-mix --split train --pairs 2000 --seed 1 --objects all \
  --set same_category_prob=0.5 --set floating_share=0.3
$O train data/train-mix --preset lite --out "$OUT-mix" --epochs 4 \
  --set batch_size=8 --set optim.lr=1e-4 --set seed=0 --set augment.full_epochs=2 \
  --set init_checkpoint="$OUT/oryon-lite.safetensors"
mkdir -p src/oryon/checkpoints
cp "$OUT-mix/oryon-lite.safetensors" src/oryon/checkpoints/oryon-lite.safetensors
cp "$OUT-mix/train_log.json" src/oryon/checkpoints/train_log.json
