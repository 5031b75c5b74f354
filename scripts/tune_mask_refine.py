"""Pick the mask refinement's settings on a validation split (never on the test split).

    .venv/bin/python scripts/tune_mask_refine.py data/val --split train --limit 100 \
        --grid mask_refinement.keep_threshold=0.3,0.4,0.5 --grid mask_refinement.concave_deg=20,30,45

The network's probabilities of both views of the first `--limit` pairs are computed once (cached in
`--cache`, default DATA/mask_probs_<split>.npz); then every combination of the `--grid` settings
(`--set` syntax, comma-separated values) refines them, and a table prints, per setting, the mIoU and
the mask outcome counts over all views (hit / partial / miss / empty; misses on another object or on
the background), with mask_refine=none as the first row. `--mode joint` tunes the joint refinement
(`mask_refine=joint`, both views of a pair together).

`--network-prompt object` gives the network the word "object" (or another variant of
`oryon.data.prompts`) while the refinement still reads the pair's own prompt: on validation objects,
which the network was trained on, this stands in for an object it has never seen, so that training-free
cues (colour, size and shape words, class grounding) can be judged where the network cannot ground.
"""
from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.data.prompts import PROMPT_VARIANTS
from oryon.evaluation.masks import ground_truth, markdown_header, markdown_row, network_probabilities, score_masks
from oryon.pipeline import OryonPipeline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="train")
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("--model", default="lite")
    ap.add_argument("--cache")
    ap.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...")
    ap.add_argument("--mode", default="depth", choices=["depth", "joint"], help="the refinement the grid tunes")
    ap.add_argument("--network-prompt", default="full", choices=PROMPT_VARIANTS,
                    help="the prompt variant the network sees (the refinement reads the full prompt)")
    a = ap.parse_args()
    if a.split == "test":
        raise SystemExit("tune on a validation split (e.g. `oryon synth DATA --split train --seed 7`), not on test")
    ds = BopDataset(a.data, a.split)
    pairs = load_pairs(pairs_path(a.data, a.split))[: a.limit]
    pipe = OryonPipeline.from_pretrained(a.model)
    default_cache = Path(a.data) / f"mask_probs_{a.split}{'' if a.network_prompt == 'full' else '_' + a.network_prompt}.npz"
    probs = network_probabilities(pipe, ds, pairs, a.network_prompt, cache=Path(a.cache) if a.cache else default_cache)
    truth = ground_truth(ds, pairs)
    keys = [g.split("=", 1)[0] for g in a.grid]
    values = [g.split("=", 1)[1].split(",") for g in a.grid]
    settings = [["mask_refine=none"]] + [[f"mask_refine={a.mode}"] + [f"{k}={v}" for k, v in zip(keys, combo)]
                                         for combo in itertools.product(*values)]
    print(markdown_header())
    for overrides in settings:
        print(markdown_row(score_masks(pipe, probs, truth, overrides)), flush=True)


if __name__ == "__main__":
    main()
