#!/usr/bin/env bash
# Issue-3 table: upper bound and local-feature baselines on the 200 test pairs, oracle masks.
set -euo pipefail
cd "$(dirname "$0")/.."
# The paper's matching and registration (the defaults before shape matching): these tables keep it.
PAPER="--set pipeline.matching.descriptor=visual --set pipeline.registration.verify=false --set pipeline.registration.icp=false --set pipeline.registration.ransac_iterations=5000 --set pipeline.registration.ransac_edge_ratio=0"
D=${DATA:-data/bench}; R=${RUNS:-runs/eval}; W=${WORKERS:-2}
.venv/bin/oryon evaluate $D --method gt-corr --prior oracle --solver spectral --out $R/gt-corr --workers $W $PAPER
.venv/bin/oryon evaluate $D --method sift --prior oracle --solver ransac --out $R/sift-oracle-ransac --workers $W $PAPER
.venv/bin/oryon evaluate $D --method sift --prior oracle --solver spectral --out $R/sift-oracle-spectral --workers $W $PAPER
.venv/bin/oryon evaluate $D --method xfeat --prior oracle --solver spectral --out $R/xfeat-oracle-spectral --workers $W $PAPER
.venv/bin/oryon evaluate $D --method xfeat --prior oracle --solver ransac --out $R/xfeat-oracle-ransac --workers $W $PAPER
.venv/bin/oryon table $R/gt-corr $R/sift-oracle-ransac $R/sift-oracle-spectral $R/xfeat-oracle-ransac \
  $R/xfeat-oracle-spectral --out $R/baselines.md
