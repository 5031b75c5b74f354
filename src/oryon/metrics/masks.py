"""Mask quality: IoU of predicted vs GT visible masks, and the mIoU that the paper reports."""
from __future__ import annotations

import numpy as np

from oryon.errors import OryonInputError


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Intersection over union of two (H, W) masks (non-zero = inside).

    Returns 0.0 when both are empty, as BOP's mask error (1 - IoU) is 1 for an empty union.
    """
    pred, gt = np.asarray(pred).astype(bool), np.asarray(gt).astype(bool)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise OryonInputError(f"masks must be (H, W) of one size, got {pred.shape} and {gt.shape}")
    union = int((pred | gt).sum())
    return float((pred & gt).sum()) / union if union else 0.0


def pair_ious(pred_a: np.ndarray, gt_a: np.ndarray, pred_q: np.ndarray, gt_q: np.ndarray) -> dict:
    """IoUs of one anchor/query pair: {'iou_anchor', 'iou_query', 'iou' (their mean)}, each in 0..1."""
    iou_a, iou_q = mask_iou(pred_a, gt_a), mask_iou(pred_q, gt_q)
    return {"iou_anchor": iou_a, "iou_query": iou_q, "iou": 0.5 * (iou_a + iou_q)}


def mean_iou(pairs: list[dict]) -> float:
    """mIoU in 0..1: the mean IoU over every predicted mask of the pairs, anchor and query alike.

    Each pair dict carries 'iou_anchor' and 'iou_query' (from `pair_ious`), so with two masks per
    pair this is also the mean over pairs of 'iou'. Pairs without IoUs are skipped; NaN if none has.
    """
    ious = [v for p in pairs for v in (p.get("iou_anchor"), p.get("iou_query")) if v is not None]
    return float(np.mean(ious)) if ious else float("nan")


# ---------------------------------------------------------------- mask outcome diagnosis
HIT_IOU = 0.5
MASK_OUTCOMES = ("hit", "partial", "miss", "empty")  # best to worst
MASK_PLACES = ("target", "other object", "background")


def mask_outcome(pred: np.ndarray, gt: np.ndarray, others: list[np.ndarray] | tuple = ()) -> dict:
    """Classify one predicted mask against the target's GT visible mask.

    Args:
        pred: (H, W) predicted mask; gt: (H, W) GT visible mask of the target.
        others: (H, W) GT visible masks of the image's other annotated objects.
    Returns:
        {'outcome': 'hit' (IoU >= 0.5) | 'partial' (IoU < 0.5, most of the mask on the target) |
         'miss' (most of the mask off the target) | 'empty' (no pixel),
         'on': 'target' for a hit or partial; for a miss the larger of 'other object' (the union of
         `others`) and 'background' (everything else); None if empty,
         'fractions': share of the mask's pixels on each of those places, 0..1}.
    """
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    iou = mask_iou(pred, gt)  # also checks the shapes
    other = np.zeros_like(gt)
    for m in others:
        if np.shape(m) != gt.shape:
            raise OryonInputError(f"other object mask {np.shape(m)} does not match the target's {gt.shape}")
        other |= np.asarray(m, bool)
    n = int(pred.sum())
    if n == 0:
        return {"outcome": "empty", "on": None, "fractions": {p: 0.0 for p in MASK_PLACES}}
    on_target = pred & gt
    on_other = pred & other & ~gt  # a pixel of the target counts for the target
    fractions = {"target": on_target.sum() / n, "other object": on_other.sum() / n}
    fractions["background"] = 1.0 - fractions["target"] - fractions["other object"]
    fractions = {k: float(v) for k, v in fractions.items()}
    if fractions["target"] >= 0.5:  # IoU >= 0.5 implies this
        outcome, on = ("hit" if iou >= HIT_IOU else "partial"), "target"
    else:
        outcome, on = "miss", max(MASK_PLACES[1:], key=fractions.__getitem__)
    return {"outcome": outcome, "on": on, "fractions": fractions}


def pair_mask_outcomes(anchor: dict, query: dict) -> dict:
    """Pair-JSON fields from the `mask_outcome` of both views: 'mask_outcome' and 'mask_on', each
    {'anchor': ..., 'query': ...}, and 'mask_outcome_pair', the worse of the two outcomes."""
    worse = max(anchor["outcome"], query["outcome"], key=MASK_OUTCOMES.index)
    return {"mask_outcome": {"anchor": anchor["outcome"], "query": query["outcome"]},
            "mask_on": {"anchor": anchor["on"], "query": query["on"]},
            "mask_outcome_pair": worse}


def summarize_mask_outcomes(pairs: list[dict]) -> dict:
    """Mask outcome counts and the AR per outcome over evaluated pairs (pair dicts as the runner writes).

    Returns {'views': counts over every anchor and query mask, per outcome, and for misses per place
    ('miss on other object', 'miss on background'); 'pairs': per pair outcome (the worse view) its
    count and AR in 0..100 (a failed pair scores 0; None when no pair has that outcome)}.
    Pairs without 'mask_outcome' (older runs) are skipped.
    """
    rated = [p for p in pairs if p.get("mask_outcome")]
    views = {o: 0 for o in MASK_OUTCOMES} | {"miss on other object": 0, "miss on background": 0}
    for p in rated:
        for side in ("anchor", "query"):
            outcome = p["mask_outcome"][side]
            views[outcome] += 1
            if outcome == "miss":
                views[f"miss on {p['mask_on'][side]}"] += 1
    by_pair = {}
    for o in MASK_OUTCOMES:
        ars = [0.0 if p.get("failed") else float(p["AR"]) for p in rated if p["mask_outcome_pair"] == o]
        by_pair[o] = {"count": len(ars), "AR": 100.0 * float(np.mean(ars)) if ars else None}
    return {"views": views, "pairs": by_pair}


def mask_outcome_table(outcomes: dict) -> str:
    """Markdown table of `summarize_mask_outcomes`: per outcome, the view count and the pairs' count and AR."""
    lines = ["| Mask outcome | Views | Pairs (worse view) | AR of those pairs |", "| :-- | --: | --: | --: |"]
    for o in MASK_OUTCOMES:
        pair = outcomes["pairs"][o]
        ar = "-" if pair["AR"] is None else f"{pair['AR']:.1f}"
        lines.append(f"| {o} | {outcomes['views'][o]} | {pair['count']} | {ar} |")
    for place in ("other object", "background"):
        lines.append(f"| miss on {place} | {outcomes['views'][f'miss on {place}']} | | |")
    return "\n".join(lines) + "\n"
