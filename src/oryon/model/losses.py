"""Training losses (paper Sec. "Optimization").

Feature loss: hardest-contrastive on the GT matches, with dist(f, g) = 0.5 * (1 - cos(f, g)):

    l_P = mean_{(i,j) in P} (dist(f^A_i, f^Q_j) - mu_P)_+
    l_N = mean_{(i,j) in P} 0.5 (mu_N - min_{k in N_i} dist(f^A_i, f^A_k))_+ + 0.5 (same for j in Q)

where the candidate negatives N_i of a matched point are the other matched points of the same image
at least tau away from it. Coordinates, and so tau, are in pixels of the OUTPUT feature map (192 x 192
by default; tau = 5 there is ~13 px of a 480-row image), as in the authors' code. Points with no
candidate negative are left out of l_N. Mask loss: soft Dice on sigmoid(logits).

    loss = lambda_M * l_M + lambda_P * l_P + lambda_N * l_N
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from oryon.errors import OryonInputError
from oryon.settings import setting, validate_settings


@dataclass
class LossConfig:
    pos_margin: float = setting(0.2, ge=0.0, le=1.0)  # mu_P
    neg_margin: float = setting(0.9, ge=0.0, le=1.0)  # mu_N
    neg_radius: float = setting(5.0, ge=0.0)  # tau, output feature-map pixels
    lambda_pos: float = setting(0.5, ge=0.0)
    lambda_neg: float = setting(0.5, ge=0.0)
    lambda_mask: float = setting(1.0, ge=0.0)

    def __post_init__(self) -> None:
        validate_settings(self)


def feature_distance(a: Tensor, b: Tensor) -> Tensor:
    """0.5 * (1 - cosine similarity) along the last dim: 0 same direction, 1 opposite."""
    return 0.5 * (1.0 - F.cosine_similarity(a, b, dim=-1, eps=1e-8))


def sample_features(feats: Tensor, coords: Tensor) -> Tensor:
    """Features (B, D, H, W) at grid coordinates (B, M, 2) as (u, v), nearest cell -> (B, M, D)."""
    b, d, h, w = feats.shape
    u = coords[..., 0].round().long().clamp(0, w - 1)
    v = coords[..., 1].round().long().clamp(0, h - 1)
    idx = (v * w + u).unsqueeze(1).expand(-1, d, -1)  # (B, D, M)
    return feats.flatten(2).gather(2, idx).transpose(1, 2)


def _masked_mean(values: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Per-row mean of ``values`` over ``mask`` (B, M) and whether the row had any entry."""
    n = mask.sum(-1)
    return (values * mask).sum(-1) / n.clamp(min=1), n > 0


def _hardest_negative_hinge(f: Tensor, x: Tensor, valid: Tensor, radius: float, margin: float) -> tuple[Tensor, Tensor]:
    """(mu_N - min_k dist(f_i, f_k))_+ over the candidates of each point: (B, M), has-candidate (B, M)."""
    fn = F.normalize(f, dim=-1, eps=1e-8)
    dist = 0.5 * (1.0 - fn @ fn.transpose(1, 2))  # (B, M, M), as feature_distance but one matmul
    far = torch.cdist(x, x) >= radius
    eye = torch.eye(f.shape[1], dtype=torch.bool, device=f.device)
    cand = far & ~eye & valid.unsqueeze(1) & valid.unsqueeze(2)
    hardest = dist.masked_fill(~cand, float("inf")).min(-1).values
    has = cand.any(-1)
    return F.relu(margin - hardest.masked_fill(~has, margin)), has


def hardest_contrastive_loss(
    feats_a: Tensor, feats_q: Tensor, coords_a: Tensor, coords_q: Tensor, valid: Tensor, cfg: LossConfig = LossConfig()
) -> dict[str, Tensor]:
    """l_P and l_N (means over the pairs of the batch that have matches).

    feats_*: (B, D, H, W); coords_*: (B, M, 2) float (u, v) on that grid; valid: (B, M) bool.
    """
    if coords_a.shape != coords_q.shape or coords_a.shape[:2] != valid.shape or coords_a.shape[-1] != 2:
        raise OryonInputError("match coordinates must be (B, M, 2) for A and Q with a (B, M) validity mask")
    valid = valid.bool()
    fa, fq = sample_features(feats_a, coords_a), sample_features(feats_q, coords_q)
    pos, has_pos = _masked_mean(F.relu(feature_distance(fa, fq) - cfg.pos_margin), valid)
    hinge_a, cand_a = _hardest_negative_hinge(fa, coords_a.float(), valid, cfg.neg_radius, cfg.neg_margin)
    hinge_q, cand_q = _hardest_negative_hinge(fq, coords_q.float(), valid, cfg.neg_radius, cfg.neg_margin)
    neg_a, has_a = _masked_mean(hinge_a, cand_a)
    neg_q, has_q = _masked_mean(hinge_q, cand_q)
    zero = feats_a.sum() * 0.0  # keeps the graph when a batch has no match at all
    mean = lambda v, m: (v * m).sum() / m.sum() if m.any() else zero  # noqa: E731
    return {"pos": mean(pos, has_pos), "neg": 0.5 * mean(neg_a, has_a) + 0.5 * mean(neg_q, has_q)}


def dice_loss(logits: Tensor, target: Tensor, eps: float = 1.0) -> Tensor:
    """Soft Dice loss per image: 1 - (2 sum(p t) + eps) / (sum p + sum t + eps); (B, 1, H, W) -> (B,)."""
    if logits.shape != target.shape:
        raise OryonInputError(f"mask logits {tuple(logits.shape)} and target {tuple(target.shape)} differ")
    p = torch.sigmoid(logits).flatten(1)
    t = target.float().flatten(1)
    return 1.0 - (2.0 * (p * t).sum(-1) + eps) / (p.sum(-1) + t.sum(-1) + eps)


def mask_iou(logits: Tensor, target: Tensor, threshold: float = 0.5) -> Tensor:
    """IoU of sigmoid(logits) > threshold with the target, per image (B,); empty union -> 1."""
    pred = (torch.sigmoid(logits) > threshold).flatten(1)
    t = target.bool().flatten(1)
    union = (pred | t).sum(-1)
    return torch.where(union > 0, (pred & t).sum(-1) / union.clamp(min=1), torch.ones_like(union, dtype=torch.float))


class OryonLoss(nn.Module):
    """Total loss of a batch from the model outputs (see ``oryon.training.module`` for the batch keys)."""

    def __init__(self, cfg: LossConfig = LossConfig()):
        super().__init__()
        self.cfg = cfg

    def forward(self, out: dict[str, Tensor], batch: dict) -> dict[str, Tensor]:
        # margins and Dice sums in full precision, also under bf16 autocast
        with torch.autocast(out["feats_a"].device.type, enabled=False):
            return self._forward({k: v.float() for k, v in out.items()}, batch)

    def _forward(self, out: dict[str, Tensor], batch: dict) -> dict[str, Tensor]:
        size = out["mask_logits_a"].shape[-2:]
        targets = [batch["mask_a"], batch["mask_q"]]
        targets = [t if t.shape[-2:] == size else F.interpolate(t.float(), size=size, mode="nearest") for t in targets]
        mask = 0.5 * (dice_loss(out["mask_logits_a"], targets[0]).mean() + dice_loss(out["mask_logits_q"], targets[1]).mean())
        feat = hardest_contrastive_loss(
            out["feats_a"], out["feats_q"], batch["match_a"], batch["match_q"], batch["match_valid"], self.cfg
        )
        c = self.cfg
        total = c.lambda_mask * mask + c.lambda_pos * feat["pos"] + c.lambda_neg * feat["neg"]
        with torch.no_grad():
            iou = 0.5 * (mask_iou(out["mask_logits_a"], targets[0]).mean() + mask_iou(out["mask_logits_q"], targets[1]).mean())
        return {"loss": total, "mask": mask, "pos": feat["pos"], "neg": feat["neg"], "iou": iou}
