"""Pick the depth-aware mask refinement's settings on a validation split (never on the test split).

    .venv/bin/python scripts/tune_mask_refine.py data/val --split train --limit 100 \
        --grid mask_refinement.keep_threshold=0.3,0.4,0.5 --grid mask_refinement.concave_deg=20,30,45

The network's probabilities of both views of the first `--limit` pairs are computed once (cached in
`--cache`, default DATA/mask_probs_<split>.npz); then every combination of the `--grid` settings
(`--set` syntax, comma-separated values) refines them, and a table prints, per setting, the mIoU and
the mask outcome counts over all views (hit / partial / miss / empty; misses on another object or on
the background), with mask_refine=none as the first row.
"""
from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from oryon.config import PipelineConfig, apply_overrides
from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.evaluation.runner import other_visible_masks
from oryon.metrics import MASK_OUTCOMES, mask_iou, mask_outcome
from oryon.pipeline import OryonPipeline


def _views(ds: BopDataset, pairs):
    """(scene, image, gt index, prompt) of every anchor and query view of the pairs."""
    for p in pairs:
        yield p.scene_a, p.im_a, p.gt_idx_a, p.prompt
        yield p.scene_q, p.im_q, p.gt_idx_q, p.prompt


def network_probabilities(pipe: OryonPipeline, ds: BopDataset, pairs, cache: Path) -> list[np.ndarray]:
    if cache.is_file():
        with np.load(cache) as f:
            probs = [f[f"p{i}"] for i in range(len(f.files))]
        if len(probs) == 2 * len(pairs):
            return probs
    probs = []
    for p in pairs:
        prob_a, prob_q = pipe.predict_probabilities(ds.view(p.scene_a, p.im_a), ds.view(p.scene_q, p.im_q), p.prompt)
        probs += [prob_a, prob_q]
    np.savez_compressed(cache, **{f"p{i}": pr for i, pr in enumerate(probs)})
    return probs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="train")
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("--model", default="lite")
    ap.add_argument("--cache")
    ap.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...")
    a = ap.parse_args()
    if a.split == "test":
        raise SystemExit("tune on a validation split (e.g. `oryon synth DATA --split train --seed 7`), not on test")
    ds = BopDataset(a.data, a.split)
    pairs = load_pairs(pairs_path(a.data, a.split))[: a.limit]
    pipe = OryonPipeline.from_pretrained(a.model)
    cache = Path(a.cache) if a.cache else Path(a.data) / f"mask_probs_{a.split}.npz"
    probs = network_probabilities(pipe, ds, pairs, cache)
    views = [(ds.view(s, i), ds.mask_visib(s, i, g), other_visible_masks(ds, s, i, g)) for s, i, g, _ in _views(ds, pairs)]

    keys = [g.split("=", 1)[0] for g in a.grid]
    values = [g.split("=", 1)[1].split(",") for g in a.grid]
    settings = [["mask_refine=none"]] + [["mask_refine=depth"] + [f"{k}={v}" for k, v in zip(keys, combo)]
                                         for combo in itertools.product(*values)]
    header = ["setting", "mIoU", *MASK_OUTCOMES, "miss on other object", "miss on background", "s/view"]
    print("| " + " | ".join(header) + " |\n|" + " --: |" * len(header))
    for overrides in settings:
        pipe.cfg = apply_overrides(PipelineConfig(), overrides)
        t0 = time.perf_counter()
        masks = [pipe.image_mask(prob, view) for prob, (view, _, _) in zip(probs, views)]
        seconds = (time.perf_counter() - t0) / len(masks)
        ious = [mask_iou(m, gt) for m, (_, gt, _) in zip(masks, views)]
        outcomes = [mask_outcome(m, gt, others) for m, (_, gt, others) in zip(masks, views)]
        counts = [sum(o["outcome"] == name for o in outcomes) for name in MASK_OUTCOMES]
        misses = [sum(o["outcome"] == "miss" and o["on"] == place for o in outcomes)
                  for place in ("other object", "background")]
        label = " ".join(overrides[1:]) or overrides[0]
        print(f"| {label} | {100 * np.mean(ious):.1f} | " + " | ".join(map(str, counts + misses)) + f" | {seconds:.3f} |",
              flush=True)


if __name__ == "__main__":
    main()
