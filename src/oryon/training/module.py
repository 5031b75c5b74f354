"""Lightning module for Oryon: trains fusion + decoder with the paper's losses and schedule.

Batch dict (B pairs; produced by the data module, collated with torch's default collate):

==================  =========================  ==================================================
key                 shape / type               meaning
==================  =========================  ==================================================
enc_a, enc_q        dict[str, Tensor]          cached encoder outputs (``EncodedImage.to_dict``):
                                               ``visual`` (B, Dv, h, w), ``guidance.0`` (B, Cg, h, w),
                                               ``guidance.1`` (B, C1, 2h, 2w), ``guidance.2`` (B, C2, 4h, 4w)
text                (B, N, Dt) float           cached text features of the prompt (N = 80 templates)
mask_a, mask_q      (B, 1, S, S) float {0, 1}  GT object masks at the output resolution
                                               (S = ``model.cfg.output_size``, 192 by default)
match_a, match_q    (B, M, 2) float            GT matches as (u, v) on the S x S output grid
                                               (``oryon.model.pixels_to_grid(uv, (H, W), (S, S))``),
                                               padded to a fixed M (e.g. 256)
match_valid         (B, M) bool                which of the M rows are real matches
==================  =========================  ==================================================

Training always runs on cached encoder outputs (`oryon.training.cache`): the frozen encoders never
run per step. Image-level augmentation (photometric jitter, recolouring the target with its prompt,
`oryon.data.augment`) is therefore made once, as ``augment.copies`` extra encoded copies of each
pair, and each step draws one copy; flips act on the cached maps.
On CPUs with AMX / AVX512-BF16, ``Trainer(precision="bf16-mixed")`` runs fusion + decoder several
times faster than fp32 (the losses are always computed in fp32).
``augment_sample`` applies the paper's augmentations to one UNBATCHED sample (same keys, no B).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import lightning as L
import torch
from torch import Tensor

from oryon.data.augment import ColourAugmentConfig
from oryon.settings import setting, validate_settings
from oryon.model.encoders import EncodedImage
from oryon.model.factory import config_to_dict, save_checkpoint
from oryon.model.losses import LossConfig, OryonLoss
from oryon.model.oryon import OryonModel


@dataclass
class OptimConfig:
    """Paper: Adam, lr 1e-4 -> 1e-5 with cosine annealing, weight decay 5e-4."""

    lr: float = setting(1e-4, gt=0.0)
    min_lr: float = setting(1e-5, ge=0.0)
    weight_decay: float = setting(5e-4, ge=0.0)

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass
class AugmentConfig:
    """Each view is flipped independently, as in the authors' code. Their colour jitter needs raw
    images: here `copies` augmented copies of each pair are encoded once (`colour` says how), and a
    step draws the original or one of them. copies = 0: flips only."""

    hflip_prob: float = setting(0.5, ge=0.0, le=1.0)
    vflip_prob: float = setting(0.5, ge=0.0, le=1.0)
    copies: int = setting(1, ge=0)
    colour: ColourAugmentConfig = field(default_factory=ColourAugmentConfig)
    # Train on crops of crop_tokens x crop_tokens encoder cells (a multiple of the fusion window)
    # around the target, 4x less work per view at 12 of 24; the last `full_epochs` epochs see whole
    # images, as inference does. 0 = never crop.
    crop_tokens: int = setting(12, ge=0)
    crop_target_prob: float = setting(0.7, ge=0.0, le=1.0)  # else the crop is anywhere (maybe no target)
    full_epochs: int = setting(1, ge=0)
    # Prompt switching: a sample names another object visible in one view of the pair, as a pair of
    # that view with itself. The pair's own target is usually the only object its two scenes share,
    # so without it the prompt rarely decides between the objects of one image.
    switch_prob: float = setting(0.0, ge=0.0, le=1.0)

    def __post_init__(self) -> None:
        validate_settings(self)


def flip_view(sample: dict, view: str, horizontal: bool, vertical: bool) -> dict:
    """Flip one view (``"a"`` or ``"q"``) of an unbatched sample: cached maps, mask and matches.

    Every map covers the same image, so flipping each along its own last axis keeps them aligned;
    grid coordinates map as u -> S - 1 - u. A flipped cached map is only an approximation of the
    features of the flipped image (the encoders are not flip-equivariant).
    """
    dims = [d for d, on in ((-1, horizontal), (-2, vertical)) if on]
    if not dims:
        return sample
    out = dict(sample)
    if f"enc_{view}" in sample:
        out[f"enc_{view}"] = {k: v.flip(dims) for k, v in sample[f"enc_{view}"].items()}
    mask = sample[f"mask_{view}"]
    out[f"mask_{view}"] = mask.flip(dims)
    uv = sample[f"match_{view}"].clone()
    s_v, s_u = mask.shape[-2:]
    if horizontal:
        uv[:, 0] = s_u - 1 - uv[:, 0]
    if vertical:
        uv[:, 1] = s_v - 1 - uv[:, 1]
    out[f"match_{view}"] = uv
    return out


def crop_view(sample: dict, view: str, top: int, left: int, size: int) -> dict:
    """Crop one view of an unbatched sample to `size` x `size` cells of its coarsest map from
    (`top`, `left`); finer maps, the mask and the matches follow. A match stays valid only where it
    lies in the crop (matches are (u, v) on the mask grid)."""
    out = dict(sample)
    enc = sample[f"enc_{view}"]
    coarse = enc["visual"].shape[-1]
    crop = lambda t: t[..., top * (t.shape[-2] // coarse): (top + size) * (t.shape[-2] // coarse),  # noqa: E731
                        left * (t.shape[-1] // coarse): (left + size) * (t.shape[-1] // coarse)]
    out[f"enc_{view}"] = {k: crop(v) for k, v in enc.items()}
    mask = sample[f"mask_{view}"]
    f = mask.shape[-1] // coarse
    out[f"mask_{view}"] = crop(mask)
    uv = sample[f"match_{view}"] - torch.tensor([left * f, top * f], dtype=sample[f"match_{view}"].dtype)
    inside = ((uv >= -0.5) & (uv < size * f - 0.5)).all(-1)
    out[f"match_{view}"] = uv
    out["match_valid"] = sample["match_valid"] & inside
    return out


def crop_around_target(sample: dict, size: int, target_prob: float = 1.0,
                       generator: torch.Generator | None = None) -> dict:
    """Crop each view to `size` x `size` coarse cells: with probability `target_prob` anywhere the
    centre of the target's mask stays inside the crop, else anywhere in the image (the crop may then
    hold no target: the model must learn that a window can show only other objects, and must not
    learn that the target sits in the middle of what it sees)."""
    for view in ("a", "q"):
        coarse = sample[f"enc_{view}"]["visual"].shape[-1]
        if size >= coarse:
            continue
        mask = sample[f"mask_{view}"][0]
        f = mask.shape[-1] // coarse
        ys, xs = torch.nonzero(mask > 0.5, as_tuple=True)
        u = torch.rand(3, generator=generator)
        if len(ys) and u[0] < target_prob:
            centre = torch.stack([ys.float().mean(), xs.float().mean()]) / f
            corner = centre - u[1:] * size
        else:
            corner = u[1:] * (coarse - size + 1) - 0.5
        top, left = corner.round().long().clamp(0, coarse - size).tolist()
        sample = crop_view(sample, view, top, left, size)
    return sample


def augment_sample(sample: dict, cfg: AugmentConfig = AugmentConfig(), generator: torch.Generator | None = None) -> dict:
    """Random h/v flips of each view. Returns a new dict."""
    rand = lambda: torch.rand((), generator=generator).item()  # noqa: E731
    for view in ("a", "q"):
        sample = flip_view(sample, view, rand() < cfg.hflip_prob, rand() < cfg.vflip_prob)
    return sample


class OryonLitModule(L.LightningModule):
    """Wraps an ``OryonModel``; only ``model.fusion`` and ``model.decoder`` get gradients."""

    strict_loading = False  # frozen encoder weights are not written to Lightning checkpoints

    def __init__(self, model: OryonModel, loss: LossConfig = LossConfig(), optim: OptimConfig = OptimConfig()):
        super().__init__()
        self.model = model
        self.criterion = OryonLoss(loss)
        self.optim_cfg = optim
        self.save_hyperparameters(
            {"model_config": config_to_dict(model.cfg), "loss": asdict(loss), "optim": asdict(optim)}
        )

    def forward(self, batch: dict) -> dict[str, Tensor]:
        enc_a, enc_q = EncodedImage.from_dict(batch["enc_a"]), EncodedImage.from_dict(batch["enc_q"])
        return self.model.forward_features(enc_a, enc_q, batch["text"])

    def _step(self, batch: dict, stage: str) -> Tensor:
        losses = self.criterion(self(batch), batch)
        b = batch["mask_a"].shape[0]
        self.log_dict({f"{stage}/{k}": v.detach() for k, v in losses.items()}, batch_size=b, prog_bar=False)
        self.log(f"{stage}_loss", losses["loss"].detach(), batch_size=b, prog_bar=True)
        return losses["loss"]

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        return self._step(batch, "train")

    def configure_optimizers(self):
        c = self.optim_cfg
        opt = torch.optim.Adam(self.model.trainable_parameters(), lr=c.lr, weight_decay=c.weight_decay)
        steps = max(1, int(self.trainer.estimated_stepping_batches)) if self._trainer is not None else 1
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=c.min_lr)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        keep = tuple(f"model.{n}." for n in self.model.trainable_modules())
        checkpoint["state_dict"] = {k: v for k, v in checkpoint["state_dict"].items() if k.startswith(keep)}

    def export(self, path) -> None:
        """The shippable safetensors checkpoint (trainable weights + config)."""
        save_checkpoint(self.model, path, {"epoch": self.current_epoch, "global_step": self.global_step})
