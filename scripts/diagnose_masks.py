"""Why predicted masks miss: could the RGB-D segments form the object, and how sure is the network of it?

    .venv/bin/python scripts/diagnose_masks.py data/bench0 [--split test] [--pairs 200] [--cache P.npz]

Per view (two per pair), with the default pipeline's smoothed depth and joint refinement: whether any of
the best 30 joint hypotheses hits the object (IoU >= 0.5); the IoU of the best mask the segments could
give (every segment lying mostly inside the GT mask); the network's mean probability on the object and
the highest mean probability of another segment. Printed for the views with a hit and those without.
Then, per distinct hypothesis: whether its pixels are patterned as an object's texture is when its
description says "patterned" (`oryon.data.descriptions.is_patterned`), on the object (IoU >= 0.5) and
off it, for prompts with and without "patterned".
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from oryon.data.bop import BopDataset
from oryon.data.descriptions import PATTERN_MIN_SHARE, PATTERN_MIN_WORDS, is_patterned
from oryon.data.pairs import load_pairs, pairs_path
from oryon.evaluation.masks import ground_truth, network_probabilities
from oryon.mask_refine import rgbd_segments, work_resolution
from oryon.metrics import mask_iou
from oryon.pipeline import OryonPipeline

HYPOTHESES = 30


def view_diagnosis(prob: np.ndarray, view, gt: np.ndarray, cfg) -> tuple[float, float, float]:
    """(segment-oracle IoU, mean probability on the object, best mean probability of another segment)."""
    depth, K, _, prob_work = work_resolution(prob, view, cfg)
    segments = rgbd_segments(depth, K, cfg)
    labels = segments.labels
    gt_work = cv2.resize(gt.astype(np.uint8), labels.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    ids = np.unique(labels[labels >= 0])
    inside = [k for k in ids if gt_work[labels == k].mean() >= 0.5]
    others = [prob_work[labels == k].mean() for k in ids
              if k not in inside and (labels == k).sum() >= cfg.min_segment_px]
    on_object = float(prob_work[gt_work].mean()) if gt_work.any() else 0.0
    return mask_iou(np.isin(labels, inside), gt_work), on_object, float(max(others, default=0.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--cache", type=Path, help="the network's probabilities (.npz), made if missing")
    a = ap.parse_args()
    ds = BopDataset(a.data, a.split)
    pairs = load_pairs(pairs_path(a.data, a.split))[: a.pairs]
    pipe = OryonPipeline.from_pretrained("lite")
    cfg = pipe.cfg.mask_refinement
    probs = network_probabilities(pipe, ds, pairs, cache=a.cache)
    truth = ground_truth(ds, pairs)
    rows = []  # (hit, segment-oracle IoU, probability on the object, best other)
    patterned = []  # (the prompt says "patterned", the hypothesis is on the object, it has many colours)
    for i in range(len(pairs)):
        (view_a, gt_a, _, prompt), (view_q, gt_q, _, _) = truth[2 * i], truth[2 * i + 1]
        views = pipe.smoothed_views(view_a, view_q)
        hyps = pipe.pair_mask_hypotheses(probs[2 * i], probs[2 * i + 1], *views, prompt, top=HYPOTHESES)
        for side, (view, gt) in enumerate(zip(views, (gt_a, gt_q))):
            hit = max(mask_iou(h[1 + side], gt) for h in hyps) >= 0.5
            rows.append((hit, *view_diagnosis(probs[2 * i + side], view, gt, cfg)))
            masks = {h[1 + side].tobytes(): h[1 + side] for h in hyps if h[1 + side].any()}.values()
            patterned += [("patterned" in prompt, mask_iou(m, gt) >= 0.5, is_patterned(view.rgb[m])) for m in masks]
    r = np.array(rows)
    for hit, label in ((1, "a hypothesis hits"), (0, "no hypothesis hits")):
        sel = r[:, 0] == hit
        if not sel.any():
            continue
        print(f"{label}: {int(sel.sum())} of {len(r)} views; the segments could form the object (IoU >= 0.5) "
              f"in {np.mean(r[sel, 1] >= 0.5):.2f}; network probability on the object {r[sel, 2].mean():.2f} "
              f"(below 0.05 in {np.mean(r[sel, 2] < 0.05):.2f}), best other segment {r[sel, 3].mean():.2f}")
    p = np.array(patterned, bool)
    for said in (True, False):
        on, off = (p[(p[:, 0] == said) & (p[:, 1] == hit), 2] for hit in (True, False))
        print(f"prompt {'with' if said else 'without'} \"patterned\": {PATTERN_MIN_WORDS} colour words of >= "
              f"{PATTERN_MIN_SHARE:.0%} in {on.mean():.2f} of {len(on)} hypotheses on the object, "
              f"{off.mean():.2f} of {len(off)} off it")


if __name__ == "__main__":
    main()
