"""Time per pair of the default (shape matching, mask refinement) against the paper's setting.

The pipelines run on the same pairs, interleaved pair by pair in one process, so a busy machine slows
all alike. `--prior predicted` (default) uses the network's masks, as a user's `oryon estimate` would,
and adds rows: "paper matching, default masks" (the paper's matching and registration on the default's
refined masks, the best pair only) and "default, best mask pair only" (the default matcher on those same
masks, no pose check) compare the matchers on the same masks, without the pose check; "default
matching, the network's masks" is the default's matching and registration on the network's own masks
(`mask_refine=none`: no refinement, no pose check), the pipeline as it stood before mask refinement with
only its matcher changed, and "fast setting" refines each view's mask on its own (`mask_refine=depth`,
no pose check): the two are timed against "paper setting, fp32" (issue 8's time bound); "paper
setting, fp32" is the paper's setting with both encoders in fp32, as every pipeline ran before session 8
(`encoder_dtype=auto` now runs lite's text encoder in bf16 where the CPU does so natively). `--prior
oracle` gives the GT masks, as the oracle rows of an evaluation do (the default then needs no network).

    .venv/bin/python scripts/bench_pipeline_cost.py data/bench --pairs 30 [--prior oracle]
"""
from __future__ import annotations

import argparse
import time

from oryon.cli import process_environment

process_environment()  # before torch loads: time what the `oryon` command runs

import numpy as np

from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.config import profile_overrides
from oryon.pipeline import OryonPipeline

PAPER = profile_overrides("paper")
PAPER_MATCHING = [o for o in PAPER if o.startswith(("matching.", "registration."))] + [
    "mask_refinement.pose_check=1"]  # on the default's masks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--prior", choices=["predicted", "oracle"], default="predicted")
    a = ap.parse_args()
    ds = BopDataset(a.data, a.split)
    pairs = load_pairs(pairs_path(a.data, a.split))[: a.pairs]
    pipes = {"paper setting": OryonPipeline.from_pretrained("lite", overrides=PAPER),
             "default": OryonPipeline.from_pretrained("lite")}
    if a.prior == "predicted":
        pipes["paper matching, default masks"] = OryonPipeline.from_pretrained("lite", overrides=PAPER_MATCHING)
        pipes["paper setting, fp32"] = OryonPipeline.from_pretrained("lite", overrides=PAPER + ["encoder_dtype=fp32"])
        pipes["default matching, the network's masks"] = OryonPipeline.from_pretrained("lite", overrides=["mask_refine=none"])
        pipes["fast setting"] = OryonPipeline.from_pretrained("lite", profile="fast")
        pipes["default, best mask pair only"] = OryonPipeline.from_pretrained(
            "lite", overrides=["mask_refinement.pose_check=1"])

    def masks(p):
        if a.prior == "predicted":
            return None
        return ds.mask_visib(p.scene_a, p.im_a, p.gt_idx_a), ds.mask_visib(p.scene_q, p.im_q, p.gt_idx_q)

    stages: dict[str, dict[str, list[float]]] = {k: {} for k in pipes}
    totals: dict[str, list[float]] = {k: [] for k in pipes}
    first = pairs[0]
    for pipe in pipes.values():  # warm-up: lazy imports (Open3D, faiss), first-call allocations
        pipe(ds.view(first.scene_a, first.im_a), ds.view(first.scene_q, first.im_q), first.prompt, masks(first))
    for p in pairs:
        views = ds.view(p.scene_a, p.im_a), ds.view(p.scene_q, p.im_q)
        for name, pipe in pipes.items():
            t0 = time.perf_counter()
            result = pipe(*views, p.prompt, masks(p))
            totals[name].append(time.perf_counter() - t0)
            for k, v in result.timings.items():
                stages[name].setdefault(k, []).append(v)
    for name in pipes:
        per_stage = ", ".join(f"{k} {np.sum(v) / len(pairs):.3f}" for k, v in stages[name].items())
        print(f"{name:38s} {np.mean(totals[name]):.3f} s/pair ({per_stage})")
    for base in pipes:
        if base != "default":
            print(f"ratio default / {base}: {np.mean(totals['default']) / np.mean(totals[base]):.2f}")
    if a.prior == "predicted":
        fp32 = "paper setting, fp32"  # the pipeline as issue 8 found it: its time bound
        for name in ("default matching, the network's masks", "fast setting"):
            print(f"ratio {name} / {fp32}: {np.mean(totals[name]) / np.mean(totals[fp32]):.2f}")
        ours, paper = "default, best mask pair only", "paper matching, default masks"  # the same masks
        own = {name: sum(np.sum(stages[name].get(k, [])) for k in ("matching", "registration")) / len(pairs)
               for name in (ours, paper)}
        print(f"the matchers on the same masks ({ours} / {paper}): {np.mean(totals[ours]) / np.mean(totals[paper]):.2f}"
              f" per pair; matching + registration {own[ours]:.3f} s against {own[paper]:.3f} s")


if __name__ == "__main__":
    main()
