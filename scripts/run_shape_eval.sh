#!/usr/bin/env bash
# Issue-8 table: shape-aware matching (the default) against the network's visual and fused descriptors,
# with and without pose verification, and against the FPFH, SIFT and XFeat baselines with the same masks,
# on the held-out test split (seeds 0 and 99, clean and noisy depth), oracle and predicted masks.
# Then `scripts/shape_grid.py runs/shape` prints the README's AR grid, `oryon table runs/shape/*/` every metric.
# Resumable: finished runs are skipped. On 2 cores about 1-2 min per oracle run and 5-8 per predicted run;
# ONLY_CLEAN_PREDICTED=1 leaves out the predicted-mask runs on noisy depth but the default's and FPFH's.
set -uo pipefail
cd "$(dirname "$0")/.."
R=${RUNS:-runs/shape}; W=${WORKERS:-2}
O=.venv/bin/oryon
NOV="--set pipeline.registration.verify=false"
S12="--set pipeline.mask_refinement.normal_step_px=2 --set pipeline.mask_refinement.bridge_px=1"  # session-12 segments
S11="--set pipeline.mask_refinement.max_segment_mm=600 $S12"  # the session-11 bound on an object segment's size
NOCP="--set pipeline.mask_refinement.counterpart_candidates=0 $S11"
NOCLASS="--set pipeline.mask_refinement.prompt_class_weight=0 $NOCP"
NOSHAPE="--set pipeline.mask_refinement.prompt_shape_weight=0 --set pipeline.encoder_dtype=fp32 $NOCLASS"
PAPER="--profile paper --set pipeline.mask_refine=joint --set pipeline.mask_refinement.pose_check=1"  # the paper's matching on our best mask pair
for s in 0 99; do  # the data, if missing
  [ -f data/bench$s/pairs/test.json ] || $O synth data/bench$s --split test --pairs 200 --seed $s
  [ -f data/bench$s-noisy/pairs/test.json ] || $O synth data/bench$s-noisy --split test --pairs 200 --seed $s --depth-noise
done
ev() { local name=$1 data=$2; shift 2; [ -f "$R/$name/summary.json" ] && return 0
       $O evaluate "data/$data" --out "$R/$name" --workers "$W" "$@" > "$R/$name.log" 2>&1 || echo "FAILED $name (see $R/$name.log)"; }
configs() {  # NAME ARGS... for every row of the grid
  echo "default|"
  echo "nosmooth|--set pipeline.depth_smoothing_mm=0"
  echo "geo-noverify|$NOV"
  echo "fused-verify|--set pipeline.matching.descriptor=fused"
  echo "fused-noverify|--set pipeline.matching.descriptor=fused $NOV"
  echo "visual-verify|--set pipeline.matching.descriptor=visual"
  echo "visual-noverify|--set pipeline.matching.descriptor=visual $NOV"
  echo "paper|$PAPER"
  echo "fpfh|--method fpfh"
  echo "sift|--method sift"
  echo "xfeat|--method xfeat"
}
mkdir -p "$R"
for prior in oracle predicted; do
  tag=$( [ $prior = oracle ] && echo oracle || echo pred )
  for d in s0:bench0 s99:bench99 n0:bench0-noisy n99:bench99-noisy; do
    split=${d%%:*}; data=${d#*:}
    while IFS='|' read -r name args; do
      if [ $prior = predicted ] && [ "${ONLY_CLEAN_PREDICTED:-0}" = 1 ] && [ "${split:0:1}" = n ] \
         && [ "$name" != default ] && [ "$name" != fpfh ]; then continue; fi
      # shellcheck disable=SC2086
      ev "$split-$name-$tag" "$data" --prior $prior $args
    done < <(configs)
  done
done
for s in 0 99; do  # the session-6 default: no size or shape words in joint refinement, encoders in fp32
  NOWORDS="--set pipeline.mask_refinement.prompt_size_weight=0 $NOSHAPE"
  # shellcheck disable=SC2086
  ev s$s-nosize-pred bench$s --prior predicted $NOWORDS
  # shellcheck disable=SC2086
  ev n$s-nosize-pred bench$s-noisy --prior predicted $NOWORDS
done
for s in 0 99; do  # the session-7 default: no shape words in joint refinement, both encoders in fp32
  # shellcheck disable=SC2086
  ev s$s-noshape-pred bench$s --prior predicted $NOSHAPE
  # shellcheck disable=SC2086
  ev n$s-noshape-pred bench$s-noisy --prior predicted $NOSHAPE
done
for s in 0 99; do  # the session-12 default: 2 px normals, segments grown 1 px away from every break
  # shellcheck disable=SC2086
  ev s$s-seg2px-pred bench$s --prior predicted $S12
  # shellcheck disable=SC2086
  ev n$s-seg2px-pred bench$s-noisy --prior predicted $S12
done
for s in 0 99; do  # the session-11 default: segments above a 600 mm box diagonal are scene structure
  # shellcheck disable=SC2086
  ev s$s-seg600-pred bench$s --prior predicted $S11
  # shellcheck disable=SC2086
  ev n$s-seg600-pred bench$s-noisy --prior predicted $S11
done
for s in 0 99; do  # the session-10 default: no counterpart search in the pose check
  ev s$s-nocounterpart-pred bench$s --prior predicted $NOCP
  ev n$s-nocounterpart-pred bench$s-noisy --prior predicted $NOCP
done
for s in 0 99; do  # the session-9 default: no class grounding in joint refinement
  ev s$s-noclass-pred bench$s --prior predicted $NOCLASS
  ev n$s-noclass-pred bench$s-noisy --prior predicted $NOCLASS
done
for s in 0 99; do  # quick trials of the best 4 mask pairs, not 6 (no class grounding)
  ev s$s-pc4-pred bench$s --prior predicted --set pipeline.mask_refinement.pose_check=4 $NOCLASS
  ev n$s-pc4-pred bench$s-noisy --prior predicted --set pipeline.mask_refinement.pose_check=4 $NOCLASS
done
for s in 0 99; do  # the session-8 pose check: the best 4 pairs, every trial registration in full
  ev s$s-fullcheck-pred bench$s --prior predicted --set pipeline.mask_refinement.pose_check_screen=false --set pipeline.mask_refinement.pose_check=4 $NOCLASS
  ev n$s-fullcheck-pred bench$s-noisy --prior predicted --set pipeline.mask_refinement.pose_check_screen=false --set pipeline.mask_refinement.pose_check=4 $NOCLASS
done
for s in 0 99; do  # the default without the pose check of the joint mask hypotheses
  ev s$s-nopc-pred bench$s --prior predicted --set pipeline.mask_refinement.pose_check=1
  ev n$s-nopc-pred bench$s-noisy --prior predicted --set pipeline.mask_refinement.pose_check=1
done
for s in 0 99; do  # each view refined on its own, no pose check (--profile fast); the network's own masks
  ev s$s-depth-pred bench$s --prior predicted --set pipeline.mask_refine=depth
  ev n$s-depth-pred bench$s-noisy --prior predicted --set pipeline.mask_refine=depth
  ev s$s-netmask-pred bench$s --prior predicted --set pipeline.mask_refine=none
  ev n$s-netmask-pred bench$s-noisy --prior predicted --set pipeline.mask_refine=none
done
for s in 0 99; do  # shorter pose checks: the best 2 joint pairs, then 1 or no counterpart per view (session 16)
  ev s$s-pc2cp1-pred bench$s --prior predicted --set pipeline.mask_refinement.pose_check=2 --set pipeline.mask_refinement.counterpart_candidates=1
  ev n$s-pc2cp1-pred bench$s-noisy --prior predicted --set pipeline.mask_refinement.pose_check=2 --set pipeline.mask_refinement.counterpart_candidates=1
  ev s$s-pc2cp0-pred bench$s --prior predicted --set pipeline.mask_refinement.pose_check=2 --set pipeline.mask_refinement.counterpart_candidates=0
  ev n$s-pc2cp0-pred bench$s-noisy --prior predicted --set pipeline.mask_refinement.pose_check=2 --set pipeline.mask_refinement.counterpart_candidates=0
done
for s in 0 99; do  # verification by depth alone (no colour)
  ev s$s-nocolour-oracle bench$s --prior oracle --set pipeline.registration.verify_colour_weight=0
  ev n$s-nocolour-oracle bench$s-noisy --prior oracle --set pipeline.registration.verify_colour_weight=0
done
.venv/bin/python scripts/shape_grid.py "$R" > "$R/grid.md"
$O table "$R"/*/ --out "$R/table.md"
