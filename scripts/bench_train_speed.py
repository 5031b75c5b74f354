"""Training speed of the lite model (fusion + decoder) in samples/s, whole images against crops.

    .venv/bin/python scripts/bench_train_speed.py [--batch 8] [--steps 4]

Times Adam steps of the real loss on random cached-encoder batches of the shapes `oryon train` feeds:
whole 384 px images (24 x 24 encoder cells, 192 x 192 output) and crops of `augment.crop_tokens`
(12 x 12 cells, 96 x 96 output). Run it on an idle machine: other jobs share the cores.
"""
from __future__ import annotations

import argparse
import time

import torch

from oryon.model import create_model
from oryon.training.module import AugmentConfig, OryonLitModule


def batch(model, b: int, cells: int, m: int = 256) -> dict:
    cfg = model.cfg
    g = torch.Generator().manual_seed(0)
    s = cfg.output_size * cells // cfg.grid

    def enc():
        f, d = cfg.fusion, cfg.decoder
        return {"visual": torch.randn(b, f.visual_dim, cells, cells, generator=g),
                "guidance.0": torch.randn(b, f.guidance_dim, cells, cells, generator=g),
                "guidance.1": torch.randn(b, d.guidance_dims[0], 2 * cells, 2 * cells, generator=g),
                "guidance.2": torch.randn(b, d.guidance_dims[1], 4 * cells, 4 * cells, generator=g)}

    return {"enc_a": enc(), "enc_q": enc(), "text": torch.randn(b, cfg.fusion.num_templates, cfg.fusion.text_dim, generator=g),
            "mask_a": (torch.rand(b, 1, s, s, generator=g) > 0.8).float(), "mask_q": (torch.rand(b, 1, s, s, generator=g) > 0.8).float(),
            "match_a": torch.rand(b, m, 2, generator=g) * s, "match_q": torch.rand(b, m, 2, generator=g) * s,
            "match_valid": torch.ones(b, m, dtype=torch.bool)}


def samples_per_second(lit, data: dict, steps: int) -> float:
    opt = torch.optim.Adam(lit.model.trainable_parameters(), lr=1e-4)

    def step():
        loss = lit.criterion(lit(data), data)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * data["mask_a"].shape[0] / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=4)
    a = ap.parse_args()
    torch.manual_seed(0)
    model = create_model("lite")
    lit = OryonLitModule(model)
    crop = AugmentConfig().crop_tokens
    full = samples_per_second(lit, batch(model, a.batch, model.cfg.grid), a.steps)
    cropped = samples_per_second(lit, batch(model, a.batch, crop), a.steps)
    print(f"whole images ({model.cfg.grid}x{model.cfg.grid} cells): {full:.2f} samples/s")
    print(f"crops ({crop}x{crop} cells): {cropped:.2f} samples/s ({cropped / full:.2f}x)")
    for epochs, full_epochs in ((6, 2), (12, 2), (20, 2)):
        mean = epochs / ((epochs - full_epochs) / cropped + full_epochs / full)
        print(f"a {epochs}-epoch run with {full_epochs} whole-image epochs: {mean:.2f} samples/s ({mean / full:.2f}x)")


if __name__ == "__main__":
    main()
