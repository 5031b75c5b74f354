"""Mask-only evaluation: the network's masks of a pair list, scored without registering a pose.

The network runs once per pair (its probabilities can be cached in an .npz); any number of mask
settings (`mask_refine` none / depth / joint and their `mask_refinement.*` values) are then scored
on them: mIoU over all views and the mask outcome counts (hit / partial / miss / empty, and where a
miss lay). Much cheaper than `oryon evaluate`, which also matches and registers every pair; used to
choose settings on a validation split (`scripts/tune_mask_refine.py`) and to compare checkpoints and
prompt variants (`scripts/eval_masks.py`).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from oryon.config import PipelineConfig, apply_overrides
from oryon.data.bop import BopDataset
from oryon.data.pairs import Pair
from oryon.data.prompts import pair_prompt
from oryon.evaluation.runner import other_visible_masks
from oryon.metrics import MASK_OUTCOMES, mask_iou, mask_outcome

HEADER = ["setting", "mIoU", *MASK_OUTCOMES, "miss on other object", "miss on background", "s/pair"]


def _cache_key(pipe, pairs: list[Pair], variant: str) -> str:
    """What cached probabilities depend on: the trained weights (not the model's name: "lite" names
    whichever checkpoint is shipped), the encoders' precision, the prompt variant and the pairs."""
    import hashlib
    import json

    h = hashlib.sha256()
    for name, t in sorted(pipe.model.trainable_state_dict().items()):
        h.update(name.encode() + t.detach().cpu().contiguous().numpy().tobytes())
    precision = [str(d) for d in pipe.model.encoder_autocast]
    return json.dumps([h.hexdigest(), precision, variant, [p.pair_id for p in pairs]])


def network_probabilities(pipe, ds: BopDataset, pairs: list[Pair], variant: str = "full",
                          cache: str | Path | None = None) -> list[np.ndarray]:
    """[prob_a, prob_q] of every pair, flattened (2 * len(pairs) arrays of (h, w)); cached in `cache`,
    which is reused only for the same weights, prompt variant and pairs."""
    key = _cache_key(pipe, pairs, variant) if cache is not None else None
    if cache is not None and Path(cache).is_file():
        with np.load(cache) as f:
            if "key" in f.files and str(f["key"]) == key:
                return [f[f"p{i}"] for i in range(2 * len(pairs))]
    probs = []
    for p in pairs:
        prob_a, prob_q = pipe.predict_probabilities(ds.view(p.scene_a, p.im_a), ds.view(p.scene_q, p.im_q),
                                                    pair_prompt(p.prompt, ds.objects.get(p.obj_id, {}), variant))
        probs += [prob_a, prob_q]
    if cache is not None:
        from oryon.io import atomic_write

        arrays = {f"p{i}": pr for i, pr in enumerate(probs)}
        atomic_write(cache, lambda tmp: np.savez_compressed(tmp, key=np.array(key), **arrays))
    return probs


def ground_truth(ds: BopDataset, pairs: list[Pair], variant: str = "full") -> list[tuple]:
    """(view, visible GT mask, other objects' visible masks, prompt) of every anchor and query, flattened."""
    out = []
    for p in pairs:
        prompt = pair_prompt(p.prompt, ds.objects.get(p.obj_id, {}), variant)
        for s, i, g in ((p.scene_a, p.im_a, p.gt_idx_a), (p.scene_q, p.im_q, p.gt_idx_q)):
            out.append((ds.view(s, i), ds.mask_visib(s, i, g), other_visible_masks(ds, s, i, g), prompt))
    return out


def score_masks(pipe, probs: list[np.ndarray], truth: list[tuple], overrides: list[str]) -> dict:
    """mIoU (%), outcome counts and seconds per pair of the masks made with `overrides` (`--set`
    strings on a default PipelineConfig) from the network's `probs` (see `network_probabilities`)."""
    pipe.cfg = apply_overrides(PipelineConfig(), overrides)
    t0 = time.perf_counter()
    masks = [m for i in range(0, len(truth), 2)  # anchor and query of a pair together (joint needs both)
             for m in pipe.pair_masks(probs[i], probs[i + 1], truth[i][0], truth[i + 1][0], truth[i][3])]
    seconds = (time.perf_counter() - t0) / max(len(truth) // 2, 1)
    outcomes = [mask_outcome(m, gt, others) for m, (_, gt, others, _) in zip(masks, truth)]
    row = {"setting": " ".join(overrides) or "default",
           "mIoU": 100 * float(np.mean([mask_iou(m, gt) for m, (_, gt, _, _) in zip(masks, truth)]))}
    row.update({name: sum(o["outcome"] == name for o in outcomes) for name in MASK_OUTCOMES})
    for place in ("other object", "background"):
        row[f"miss on {place}"] = sum(o["outcome"] == "miss" and o["on"] == place for o in outcomes)
    row["s/pair"] = seconds
    return row


def markdown_row(row: dict) -> str:
    cells = [row["setting"], f"{row['mIoU']:.1f}", *(str(row[k]) for k in HEADER[2:-1]), f"{row['s/pair']:.3f}"]
    return "| " + " | ".join(cells) + " |"


def markdown_header() -> str:
    return "| " + " | ".join(HEADER) + " |\n|" + " --: |" * len(HEADER)
