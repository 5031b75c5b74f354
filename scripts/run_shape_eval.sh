#!/usr/bin/env bash
# Issue-8 table: shape-aware matching (the default) against the FPFH baseline and the paper's visual
# matching, on the held-out test split (seeds 0 and 99, clean and noisy depth), oracle and predicted masks.
# Resumable: finished runs are skipped. About 4 min per oracle run and 10 per predicted run on 2 cores.
set -uo pipefail
cd "$(dirname "$0")/.."
R=${RUNS:-runs/shape}; W=${WORKERS:-2}
O=.venv/bin/oryon
PAPER="--set pipeline.matching.descriptor=visual --set pipeline.registration.verify=false --set pipeline.registration.icp=false --set pipeline.registration.solver=spectral"
for s in 0 99; do  # the data, if missing
  [ -f data/bench$s/pairs/test.json ] || $O synth data/bench$s --split test --pairs 200 --seed $s
  [ -f data/bench$s-noisy/pairs/test.json ] || $O synth data/bench$s-noisy --split test --pairs 200 --seed $s --depth-noise
done
ev() { local name=$1 data=$2; shift 2; [ -f "$R/$name/summary.json" ] && return 0
       $O evaluate "data/$data" --out "$R/$name" --workers "$W" "$@" > "$R/$name.log" 2>&1 || echo "FAILED $name (see $R/$name.log)"; }
mkdir -p "$R"
for s in 0 99; do
  ev s$s-default-oracle bench$s --prior oracle
  ev s$s-fpfh-oracle bench$s --method fpfh --prior oracle
  ev s$s-default-pred bench$s --prior predicted
  ev s$s-fpfh-pred bench$s --method fpfh --prior predicted
done
for s in 0 99; do
  ev n$s-default-oracle bench$s-noisy --prior oracle
  ev n$s-fpfh-oracle bench$s-noisy --method fpfh --prior oracle
  ev n$s-default-pred bench$s-noisy --prior predicted
done
ev s99-visual-old-oracle bench99 --prior oracle $PAPER
ev s99-visual-old-pred bench99 --prior predicted $PAPER
for s in 0 99; do  # ablations, oracle masks
  ev s$s-geo-noverify-oracle bench$s --prior oracle --set pipeline.registration.verify=false
  ev s$s-fused-verify-oracle bench$s --prior oracle --set pipeline.matching.descriptor=fused
  ev s$s-visual-verify-oracle bench$s --prior oracle --set pipeline.matching.descriptor=visual
  ev s$s-paper-oracle bench$s --prior oracle $PAPER
  ev s$s-nocolour-oracle bench$s --prior oracle --set pipeline.registration.verify_colour_weight=0  # depth alone
done
for s in 0 99; do  # ablations, oracle masks, noisy depth
  ev n$s-geo-noverify-oracle bench$s-noisy --prior oracle --set pipeline.registration.verify=false
  ev n$s-nocolour-oracle bench$s-noisy --prior oracle --set pipeline.registration.verify_colour_weight=0
  ev n$s-fused-verify-oracle bench$s-noisy --prior oracle --set pipeline.matching.descriptor=fused
done
.venv/bin/oryon table $R/*/ --out $R/table.md
