#!/usr/bin/env bash
# Issue-4 tables: Oryon (shipped lite checkpoint) with predicted / oracle masks, the solver ablation,
# SIFT / XFeat with Oryon's predicted masks, and the paper's prompt ablation. Resumable.
set -euo pipefail
cd "$(dirname "$0")/.."
# The paper's matching and registration (the defaults before shape matching): these tables keep it.
PAPER="--set pipeline.matching.descriptor=visual --set pipeline.registration.verify=false --set pipeline.registration.icp=false --set pipeline.registration.ransac_iterations=5000 --set pipeline.registration.ransac_edge_ratio=0"
D=${DATA:-data/bench}; R=${RUNS:-runs/eval}; W=${WORKERS:-2}; M=${MODEL:-lite}
ev() { .venv/bin/oryon evaluate "$D" --model "$M" --workers "$W" $PAPER "$@"; }
ev --method oryon --prior predicted --solver spectral --out $R/oryon-predicted-spectral
ev --method oryon --prior oracle --solver spectral --out $R/oryon-oracle-spectral
ev --method oryon --prior predicted --solver ransac --out $R/oryon-predicted-ransac
ev --method sift --prior predicted --solver spectral --out $R/sift-predicted-spectral
ev --method xfeat --prior predicted --solver spectral --out $R/xfeat-predicted-spectral
for p in name misleading object; do
  ev --method oryon --prior predicted --solver spectral --prompt $p --out $R/oryon-prompt-$p
done
.venv/bin/oryon table $R/gt-corr $R/oryon-predicted-spectral $R/oryon-oracle-spectral $R/oryon-predicted-ransac \
  $R/sift-predicted-spectral $R/sift-oracle-spectral $R/xfeat-predicted-spectral $R/xfeat-oracle-spectral \
  --out $R/main.md
.venv/bin/oryon table $R/oryon-predicted-spectral $R/oryon-prompt-name $R/oryon-prompt-misleading \
  $R/oryon-prompt-object --out $R/prompts.md
