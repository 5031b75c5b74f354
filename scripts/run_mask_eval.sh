#!/usr/bin/env bash
# Issue-9 table: masks of the shipped lite checkpoint on the held-out test split (seeds 0 and 99), with
# each mask refinement, and the default pipeline's AR with predicted masks. Resumable.
# OLD=path/to/an/older/oryon-lite.safetensors adds its rows (e.g. `git show 48a5f7a:src/oryon/checkpoints/oryon-lite.safetensors`).
set -uo pipefail
cd "$(dirname "$0")/.."
R=${RUNS:-runs/masks}; O=.venv/bin/oryon; P=.venv/bin/python
mkdir -p "$R"
for s in 0 99; do
  [ -f data/bench$s/pairs/test.json ] || $O synth data/bench$s --split test --pairs 200 --seed $s
  for m in lite ${OLD:-}; do
    tag=$( [ "$m" = lite ] && echo new || echo old )
    [ -f "$R/$tag-s$s.json" ] || $P scripts/eval_masks.py data/bench$s --model "$m" --pairs 200 \
      --config mask_refine=none --config mask_refine=depth --config mask_refine=joint \
      --config "mask_refine=joint mask_refinement.prompt_colour_weight=0" \
      --config "mask_refine=joint mask_refinement.prompt_size_weight=0" --json "$R/$tag-s$s.json"
    for refine in joint depth; do
      [ -f "$R/s$s-$tag-$refine-pred/summary.json" ] || $O evaluate data/bench$s --out "$R/s$s-$tag-$refine-pred" \
        --prior predicted --workers 2 --set pipeline.model="$m" --set pipeline.mask_refine=$refine > "$R/s$s-$tag-$refine-pred.log" 2>&1
    done
  done
  $P scripts/bench_prompt_following.py data/bench$s --images 60 > "$R/prompt-following-s$s.txt"
done
for s in 0 99; do  # noisy depth, the default pipeline (the data as scripts/run_shape_eval.sh makes it)
  [ -f data/bench$s-noisy/pairs/test.json ] || $O synth data/bench$s-noisy --split test --pairs 200 --seed $s --depth-noise
  [ -f "$R/n$s-new-joint-pred/summary.json" ] || $O evaluate data/bench$s-noisy --out "$R/n$s-new-joint-pred" \
    --prior predicted --workers 2 > "$R/n$s-new-joint-pred.log" 2>&1
done
for v in name misleading object; do  # the paper's prompt ablation (seed 0): masks, and AR of the default pipeline
  [ -f "$R/new-s0-$v.json" ] || $P scripts/eval_masks.py data/bench0 --pairs 200 --prompt $v \
    --config mask_refine=joint --config mask_refine=none --json "$R/new-s0-$v.json"
  [ -f "$R/s0-new-joint-pred-$v/summary.json" ] || $O evaluate data/bench0 --out "$R/s0-new-joint-pred-$v" \
    --prior predicted --workers 2 --prompt $v > "$R/s0-new-joint-pred-$v.log" 2>&1
done
