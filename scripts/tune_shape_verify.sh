#!/usr/bin/env bash
# Validation rows behind the shape matcher's colour-aware verification, FPFH radius and refined-hypothesis
# count (README "Shape-aware matching"): oracle masks, 200 pairs of the validation split (training objects
# in new scenes), clean and noisy depth. Never run on the test split. Resumable: finished runs are skipped.
# About 1 min per run on 2 cores. Each row gives its settings explicitly, so it does not depend on the defaults.
set -uo pipefail
cd "$(dirname "$0")/.."
R=${RUNS:-runs/tune-shape}; O=.venv/bin/oryon
[ -f data/val/pairs/val.json ] || $O synth data/val --split val --pairs 200 --seed 5
[ -f data/val-noisy/pairs/val.json ] || $O synth data/val-noisy --split val --pairs 200 --seed 5 --depth-noise
# the settings before this tuning; each row then changes some of them
OLD="--set pipeline.registration.verify_colour_weight=0 --set pipeline.matching.geometric.feature_radius=5
     --set pipeline.registration.verify_refine=8 --set pipeline.registration.verify_flips=3
     --set pipeline.registration.ransac_iterations=50000 --set pipeline.matching.geometric.both_directions=false
     --set pipeline.matching.geometric.max_matches=1000"
mkdir -p "$R"
row() { local name=$1 data=$2; shift 2
  [ -f "$R/$name/summary.json" ] || $O evaluate "data/$data" --split val --prior oracle --out "$R/$name" --workers 2 $OLD "$@" \
    > "$R/$name.log" 2>&1 || { echo "FAILED $name (see $R/$name.log)"; return; }
  .venv/bin/python -c "import json, sys; s = json.load(open(sys.argv[1])); print(f\"| {sys.argv[2]} | {s['AR']:.1f} |\")" \
    "$R/$name/summary.json" "$name ($data: $*)"; }
echo "| run (oracle masks, 200 pairs) | AR |"; echo "| --- | --: |"
for data in val val-noisy; do
  row "$data-before" $data
  for w in 0.25 0.5 0.75 1.0; do row "$data-colour$w" $data --set pipeline.registration.verify_colour_weight=$w; done
  for s in 0.3 0.5 2.0; do row "$data-colour0.75-sigma$s" $data --set pipeline.registration.verify_colour_weight=0.75 --set pipeline.registration.verify_colour_sigma=$s; done
  C="--set pipeline.registration.verify_colour_weight=0.75 --set pipeline.registration.verify_colour_sigma=0.5"
  for r in 3 4 7; do row "$data-C-radius$r" $data $C --set pipeline.matching.geometric.feature_radius=$r; done
  for k in 16 32; do row "$data-C-radius4-refine$k" $data $C --set pipeline.matching.geometric.feature_radius=4 --set pipeline.registration.verify_refine=$k; done
  D="$C --set pipeline.matching.geometric.feature_radius=4 --set pipeline.registration.verify_refine=32"
  row "$data-D-ransac100k" $data $D --set pipeline.registration.ransac_iterations=100000
  for f in 6 10; do row "$data-D-flips$f" $data $D --set pipeline.registration.verify_flips=$f; done
  row "$data-D-matches1500" $data $D --set pipeline.matching.geometric.max_matches=1500
  row "$data-D-hypotheses100" $data $D --set pipeline.registration.verify_hypotheses=100
  F="$D --set pipeline.registration.verify_flips=10"
  row "$data-D-flips10-matches1500" $data $F --set pipeline.matching.geometric.max_matches=1500
  row "$data-D-flips10-ransac100k" $data $F --set pipeline.registration.ransac_iterations=100000
  row "$data-D-flips10-matches1500-ransac100k" $data $F --set pipeline.matching.geometric.max_matches=1500 --set pipeline.registration.ransac_iterations=100000
  G="$F --set pipeline.registration.ransac_iterations=100000 --set pipeline.matching.geometric.both_directions=true"
  for m in 1000 1500 2000; do row "$data-G-both-directions-matches$m" $data $G --set pipeline.matching.geometric.max_matches=$m; done
done
