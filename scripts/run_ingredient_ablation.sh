#!/usr/bin/env bash
# Issue-9 ablation of the stage-2 training ingredients: stage 2 of scripts/train_lite.sh again from the
# stage-1 checkpoint (STAGE1, default runs/train-lite/oryon-lite.safetensors) with one ingredient changed,
# on the same data and cached encodings (CACHE, default the shipped stage-2 run's), then masks only on the
# validation split (every epoch, to choose) and on the test splits. About 45 min of fitting per run and
# 5 min per mask evaluation on 2 CPU cores. Resumable. Masks are scored as the shipped checkpoint's rows
# were (fp32 encoders, no size or shape words), so that the rows compare.
set -uo pipefail
cd "$(dirname "$0")/.."
O=.venv/bin/oryon; P=.venv/bin/python
STAGE1=${STAGE1:-runs/train-lite/oryon-lite.safetensors}; CACHE=${CACHE:-runs/train-lite-mix/cache}; R=${RUNS:-runs/ablation}
WORDS="mask_refine=joint mask_refinement.prompt_size_weight=0 mask_refinement.prompt_shape_weight=0"
EVAL="--pairs 200 --encoder-dtype fp32"
STAGE2="--epochs 4 --set batch_size=8 --set optim.lr=1e-4 --set seed=0 --set augment.full_epochs=2 --set init_checkpoint=$STAGE1 --set cache_dir=$CACHE"
mkdir -p "$R"
[ -f data/val/pairs/val.json ] || $O synth data/val --split val --pairs 200 --seed 5
for run in "switch|--set augment.switch_prob=0.5" "nocopies|--set augment.copies=0"; do
  name=${run%%|*}
  # shellcheck disable=SC2086
  [ -f "$R/train-$name/train_log.json" ] || $O train data/train-mix --preset lite --out "$R/train-$name" $STAGE2 ${run#*|}
  for e in 1 2 3 4; do
    # shellcheck disable=SC2086
    [ -f "$R/$name-e$e-val.json" ] || $P scripts/eval_masks.py data/val --split val $EVAL --config "$WORDS" --config mask_refine=none \
      --model "$R/train-$name/epochs/oryon-lite-epoch$e.safetensors" --json "$R/$name-e$e-val.json" > "$R/$name-e$e-val.txt"
  done
  for s in 0 99; do  # EPOCH_<name> picks the epoch (the best on validation)
    e=$(eval echo "\${EPOCH_$name:-4}")
    # shellcheck disable=SC2086
    [ -f "$R/$name-e$e-s$s.json" ] || $P scripts/eval_masks.py data/bench$s $EVAL --config "$WORDS" --config mask_refine=none \
      --model "$R/train-$name/epochs/oryon-lite-epoch$e.safetensors" --json "$R/$name-e$e-s$s.json" > "$R/$name-e$e-s$s.txt"
  done
done
