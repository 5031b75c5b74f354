"""Mask-only evaluation of a checkpoint on a split: mIoU and mask outcomes, no pose (fast).

    .venv/bin/python scripts/eval_masks.py data/bench0 --model lite --pairs 200 \
        --config mask_refine=none --config mask_refine=depth --config mask_refine=joint \
        [--prompt full|name|misleading|object] [--encoder-dtype auto|bf16|fp32] [--json OUT.json]

The network runs once per pair (probabilities cached beside --json, if given); each --config (one or
more `--set` strings joined by spaces) is then scored on the same probabilities. For reporting,
also on the test split; choose settings with scripts/tune_mask_refine.py on a validation split.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.data.prompts import PROMPT_VARIANTS
from oryon.evaluation.masks import ground_truth, markdown_header, markdown_row, network_probabilities, score_masks
from oryon.io import write_json_atomic
from oryon.pipeline import OryonPipeline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--model", default="lite")
    ap.add_argument("--prompt", default="full", choices=PROMPT_VARIANTS)
    ap.add_argument("--encoder-dtype", default="auto", choices=["auto", "bf16", "fp32"],
                    help="precision of the frozen encoders (fp32: as measured before session 8)")
    ap.add_argument("--config", action="append", default=[], help="space-separated --set strings; repeatable")
    ap.add_argument("--json", help="write the rows here (and cache the network's probabilities beside it)")
    a = ap.parse_args()
    ds = BopDataset(a.data, a.split)
    pairs = load_pairs(pairs_path(a.data, a.split))[: a.pairs]
    pipe = OryonPipeline.from_pretrained(a.model, overrides=[f"encoder_dtype={a.encoder_dtype}"])
    cache = Path(a.json).with_suffix(".probs.npz") if a.json else None
    probs = network_probabilities(pipe, ds, pairs, a.prompt, cache)
    truth = ground_truth(ds, pairs, a.prompt)
    rows = []
    print(markdown_header())
    for config in a.config or ["mask_refine=depth"]:
        rows.append(score_masks(pipe, probs, truth, config.split()))
        print(markdown_row(rows[-1]), flush=True)
    if a.json:
        write_json_atomic(a.json, {"data": a.data, "split": a.split, "pairs": len(pairs), "model": a.model,
                                   "prompt": a.prompt, "rows": rows})


if __name__ == "__main__":
    main()
