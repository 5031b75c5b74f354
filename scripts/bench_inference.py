"""Inference cost per pair on this machine, per stage, for the lite and paper presets.

    .venv/bin/python scripts/bench_inference.py [--repeats 3] [--presets lite paper] [--dtypes fp32 bf16]

The paper preset runs with random weights (no CLIP / Swin weights can be had offline): its timings
are those of the real architecture (CLIP ViT-L/14-336 + Swin-B), its poses are meaningless. It is
timed per encoder precision (``--dtypes``, forced, whatever "auto" would pick here; lite in fp32 and in
"auto", which runs its text encoder in bf16 where the CPU does so natively) and with the
text embeddings of the prompt computed (a new prompt) or taken from the per-prompt cache (the same
prompt on the next pair). Training cost is read from runs/train-lite/train_log.json when present.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from oryon.cli import process_environment

process_environment()  # before torch loads: time what the `oryon` command runs

import numpy as np
import torch

from oryon.config import PipelineConfig
from oryon.demo import load_example
from oryon.matching import match_features
from oryon.model import create_model
from oryon.data.images import resize_mask
from oryon.model.oryon import bf16_supported, resolve_encoder_dtype
from oryon.pipeline import solve_pose


def timed(fn, repeats, warmup=True):
    if warmup:
        fn()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        t.append(time.perf_counter() - t0)
    return out, float(np.median(t))


def encode_text_uncached(model, prompt: str):
    """Text features of a prompt the encoder has not seen (its per-prompt cache emptied first)."""
    model.text_encoder.__dict__.get("_cache", {}).clear()
    return model.encode_text([prompt])


def fidelity(model, rgb_a, rgb_q, prompt: str, out: dict, dtype: str) -> dict:
    """How far this precision's outputs are from fp32's, same model and inputs: the mean cosine of the
    per-cell features and the IoU of the two predicted masks (logit > 0)."""
    if dtype == "fp32":
        return {}
    model.set_encoder_dtype("fp32")
    ref = model.forward_features(model.encode_images(rgb_a), model.encode_images(rgb_q), model.encode_text([prompt]))
    model.set_encoder_dtype(dtype)
    cos = torch.nn.functional.cosine_similarity(out["feats_a"], ref["feats_a"], dim=1).mean().item()
    pred, gt = out["mask_logits_a"] > 0, ref["mask_logits_a"] > 0
    iou = ((pred & gt).sum() / (pred | gt).sum().clamp(min=1)).item()
    return {"feature_cosine_vs_fp32": cos, "mask_iou_vs_fp32": iou}


@torch.no_grad()
def bench(preset: str, repeats: int, dtype: str = "fp32", warmup: bool = True) -> dict:
    anchor, query, info = load_example()
    model = create_model(preset, "oryon-lite" if preset == "lite" else None).eval()
    model.set_encoder_dtype(dtype)
    img = lambda v: torch.from_numpy(v.rgb).permute(2, 0, 1)[None].float() / 255  # noqa: E731
    enc_a, t_img = timed(lambda: model.encode_images(img(anchor)), repeats, warmup)
    enc_q = model.encode_images(img(query))
    text, t_txt = timed(lambda: encode_text_uncached(model, info["prompt"]), repeats, warmup)
    _, t_txt_cached = timed(lambda: model.encode_text([info["prompt"]]), repeats)
    out, t_head = timed(lambda: model.forward_features(enc_a, enc_q, text), repeats)
    cfg = PipelineConfig(model=preset)
    feats_a, feats_q = out["feats_a"][0].numpy(), out["feats_q"][0].numpy()
    grid = feats_a.shape[1:]
    # GT masks, so both presets match the same number of cells
    mask_a, mask_q = info["masks_gt"]
    cell_a, cell_q = resize_mask(mask_a, grid), resize_mask(mask_q, grid)
    matches, t_match = timed(lambda: match_features(feats_a, feats_q, cell_a, cell_q, anchor.size, query.size,
                                                    cfg.matching), repeats)
    _, t_reg = timed(lambda: solve_pose(matches, anchor, query, mask_a, mask_q, cfg), repeats)
    rest = t_head + t_match + t_reg
    return {**fidelity(model, img(anchor), img(query), info["prompt"], out, dtype),
            "preset": preset, "encoder_dtype": dtype, "trainable_parameters": model.num_trainable_parameters(),
            "image_encoder_s_per_image": t_img, "text_encoder_s_per_prompt": t_txt,
            "text_cached_s": t_txt_cached, "fusion_decoder_s_per_pair": t_head, "matching_s": t_match,
            "registration_s": t_reg, "total_s_per_pair": 2 * t_img + t_txt + rest,
            "total_cached_s_per_pair": 2 * t_img + t_txt_cached + rest, "threads": torch.get_num_threads()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--presets", nargs="+", default=["lite", "paper"])
    ap.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"],
                    help="encoder precisions to time for the paper preset (lite: fp32 and auto)")
    ap.add_argument("--no-warmup", action="store_true", help="no untimed first call of the encoders (heavy runs)")
    a = ap.parse_args()
    rows = [bench(p, a.repeats, d, not a.no_warmup) for p in a.presets
            for d in (a.dtypes if p == "paper" else ["fp32", "auto"])]
    print("| preset | encoders | trainable params | image enc. (s/img) | text enc. (s) | text, cached (s) | "
          "fusion+decoder (s/pair) | matching (s) | registration (s) | total (s/pair) | total, text cached (s/pair) |")
    print("| --- | --- | --: | --: | --: | --: | --: | --: | --: | --: | --: |")
    for r in rows:
        print(f"| {r['preset']} | {r['encoder_dtype']} | {r['trainable_parameters'] / 1e6:.2f} M | "
              f"{r['image_encoder_s_per_image']:.3f} | {r['text_encoder_s_per_prompt']:.3f} | {r['text_cached_s']:.4f} | "
              f"{r['fusion_decoder_s_per_pair']:.3f} | {r['matching_s']:.3f} | {r['registration_s']:.3f} | "
              f"{r['total_s_per_pair']:.2f} | {r['total_cached_s_per_pair']:.2f} |")
    for r in rows:
        if "feature_cosine_vs_fp32" in r:
            print(f"\n{r['preset']} {r['encoder_dtype']} against fp32 (same model, same pair): feature cosine "
                  f"{r['feature_cosine_vs_fp32']:.4f}, anchor mask IoU {r['mask_iou_vs_fp32']:.3f}")
    cpu = torch.device("cpu")
    print(f"\n{torch.get_num_threads()} threads; native bf16 on this CPU: {bf16_supported(cpu)}; "
          f"encoder_dtype=auto picks (image, text) {resolve_encoder_dtype('auto', cpu, 'clip_swin')} for the paper "
          f"preset, {resolve_encoder_dtype('auto', cpu, 'lite')} for lite")
    log = Path("runs/train-lite/train_log.json")
    if log.is_file():
        t = json.loads(log.read_text())
        print(f"\ntraining (lite): {t['pairs']} pairs, {t['epochs']} epochs, {t['steps']} steps, "
              f"prepare (encoder cache + GT matches) {t['prepare_seconds']:.0f} s, fit {t['fit_seconds_this_run']:.0f} s, "
              f"{t['samples_per_second']:.2f} samples/s")


if __name__ == "__main__":
    main()
