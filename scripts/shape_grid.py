"""The README's AR grid of `scripts/run_shape_eval.sh`: one row per matching setting and masks, one
column per test split (seeds 0 / 99, clean / noisy depth); predicted-mask cells also give the mIoU.

    .venv/bin/python scripts/shape_grid.py runs/shape

Reads RUNS/<split>-<setting>-<oracle|pred>/summary.json; a run not there is a "-".
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

SPLITS = (("s0", "seed 0"), ("s99", "seed 99"), ("n0", "seed 0, noisy"), ("n99", "seed 99, noisy"))
SETTINGS = (  # (run name, matching, verification)
    ("default", "**geometric (the default)**: FPFH both ways", "yes"),
    ("seg2px", "geometric, segments from 2 px normals grown 1 px away from every break (`mask_refinement.normal_step_px=2 bridge_px=1`, the session-12 default)", "yes"),
    ("seg600", "geometric, segments above a 600 mm box diagonal taken for scene structure (`mask_refinement.max_segment_mm=600`, the session-11 default)", "yes"),
    ("nocounterpart", "geometric, no counterpart search (`mask_refinement.counterpart_candidates=0`, the session-10 default)", "yes"),
    ("noclass", "geometric, masks without class grounding or counterparts (`prompt_class_weight=0`, the session-9 default)", "yes"),
    ("pc4", "geometric, no class grounding, quick trials of the best 4 mask pairs, not 6 (`pose_check=4`)", "yes"),
    ("fullcheck", "geometric, the best 4 pairs, every trial registered in full (the session-8 default)", "yes"),
    ("noshape", "geometric, no shape words, fp32 text encoder (the session-7 default)", "yes"),
    ("nosize", "geometric, no size or shape words, fp32 text encoder (the session-6 default)", "yes"),
    ("nosmooth", "geometric, raw depth (`depth_smoothing_mm=0`)", "yes"),
    ("nocolour", "geometric, verification by depth only (`verify_colour_weight=0`)", "depth only"),
    ("pc2cp1", "geometric, a shorter pose check: the best 2 pairs, then 1 counterpart per view (`mask_refinement.pose_check=2 counterpart_candidates=1`)", "yes"),
    ("pc2cp0", "geometric, the best 2 pairs, no counterparts (`mask_refinement.pose_check=2 counterpart_candidates=0`)", "yes"),
    ("nopc", "geometric, no pose check of the mask hypotheses (`mask_refinement.pose_check=1`)", "yes"),
    ("depth", "geometric, each view's mask refined on its own, no pose check (`--profile fast`: `mask_refine=depth`)", "yes"),
    ("netmask", "geometric, the network's own masks: no refinement, no pose check (`mask_refine=none`)", "yes"),
    ("geo-noverify", "geometric", "no"),
    ("fused-verify", "fused (network features + FPFH, w = 0.5)", "yes"),
    ("fused-noverify", "fused", "no"),
    ("visual-verify", "visual (the network's features)", "yes"),
    ("visual-noverify", "visual", "no"),
    ("paper", "visual, the paper's setting (spectral solver, no ICP)", "no"),
    ("fpfh", "FPFH + RANSAC + ICP (Open3D baseline, `--method fpfh`)", "no"),
    ("sift", "SIFT (ratio test, `--method sift`) + our registration", "yes"),
    ("xfeat", "XFeat + LighterGlue (`--method xfeat`) + our registration", "yes"),
)


def summary(runs: Path, name: str) -> dict | None:
    path = runs / name / "summary.json"
    return json.loads(path.read_text()) if path.is_file() else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path)
    a = ap.parse_args()
    print("| Masks | Matching | Verification | " + " | ".join(label for _, label in SPLITS) + " |")
    print("| :-- | :-- | :-- |" + " --: |" * len(SPLITS))
    for masks, tag in (("Oracle", "oracle"), ("Predicted", "pred")):
        for name, matching, verify in SETTINGS:
            runs = [summary(a.runs, f"{split}-{name}-{tag}") for split, _ in SPLITS]
            if not any(runs):
                continue
            cells = ["-" if s is None else f"{s['AR']:.1f}" + (f" ({s['mIoU']:.1f})" if tag == "pred" else "")
                     for s in runs]
            print(f"| {masks} | {matching} | {verify} | " + " | ".join(cells) + " |")
    print()
    margins = []
    for split, label in SPLITS:
        ours, fpfh = summary(a.runs, f"{split}-default-oracle"), summary(a.runs, f"{split}-fpfh-oracle")
        if ours and fpfh and fpfh["AR"] > 0:
            margins.append(f"{label} {100 * (ours['AR'] / fpfh['AR'] - 1):+.1f} %")
    if margins:
        print("Default over the FPFH baseline, oracle masks (AR): " + ", ".join(margins) + ".")


if __name__ == "__main__":
    main()
