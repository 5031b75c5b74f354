"""PointDSC (Bai et al., CVPR 2021), the learned solver the Oryon paper registers its matches with.

Our own implementation of the network, with the reference implementation's parameter names so the
released 3DMatch weights (`snapshot/PointDSC_3DMatch_release/models/model_best.pkl` with its
`config.json`, shipped by the Oryon authors in `pretrained_models.zip`) load as they are:
- spatial compatibility of correspondences i, j: beta_ij = max(0, 1 - d_ij^2 / sigma_d^2) with
  d_ij = |p_i - p_j| - |q_i - q_j| (metres);
- encoder: 1x1 conv lifting the centred 6-d correspondence (p, q) to C channels, then `num_layers` x
  [PointCN (conv, BatchNorm, ReLU), non-local block whose attention is softmax(beta * QK^T / sqrt(C))];
- a small MLP gives each correspondence a confidence; seeds are its local maxima within `nms_radius`
  (at most ratio x N); each seed's k nearest neighbours in feature space form a consensus set, weighted
  by the leading eigenvector (power iteration) of feature x spatial compatibility; a weighted Kabsch fit
  per seed gives one hypothesis, the one with the most inliers (< inlier_threshold) wins and is refined
  by reweighted least squares on its inliers (`testing` mode of the reference).
The Oryon authors call it with points in metres and `corr_pos = cat(P_a, P_q) - mean`; so does
`pointdsc_registration`, which takes and returns millimetres like every other solver here.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

from oryon.errors import OryonInputError
from oryon.settings import setting, validate_settings
from oryon.registration.result import (
    MIN_CORRESPONDENCES,
    RegistrationResult,
    check_correspondences,
    confidence,
    residuals,
    too_few,
)

MM_PER_M = 1000.0


@dataclass
class PointDSCConfig:
    """Network and inference settings; defaults are the released 3DMatch model's `config.json`.

    Lengths in metres. `inlier_threshold` is the reference constructor's default (0.10 m): the Oryon
    authors never pass it, so it stays 0.10 while nms_radius takes config.json's inlier_threshold.
    """

    in_dim: int = setting(6, choices=(6,))  # a correspondence is (p, q)
    num_layers: int = setting(12, ge=1)
    num_channels: int = setting(128, ge=2)
    num_iterations: int = setting(10, ge=1)
    ratio: float = setting(0.1, gt=0.0, le=1.0)
    sigma_d: float = setting(0.1, gt=0.0)
    k: int = setting(40, ge=1)
    nms_radius: float = setting(0.1, ge=0.0)
    inlier_threshold: float = setting(0.1, gt=0.0)
    refine_iterations: int = setting(20, ge=0)

    def __post_init__(self) -> None:
        validate_settings(self)

    @classmethod
    def from_release_json(cls, path: Path) -> "PointDSCConfig":
        """Settings from the release's `config.json`, mapped as the Oryon authors build the model."""
        try:
            raw = json.loads(Path(path).read_text())
            return cls(in_dim=int(raw["in_dim"]), num_layers=int(raw["num_layers"]),
                       num_channels=int(raw["num_channels"]), num_iterations=int(raw["num_iterations"]),
                       ratio=float(raw["ratio"]), sigma_d=float(raw["sigma_d"]), k=int(raw["k"]),
                       nms_radius=float(raw["inlier_threshold"]))
        except (OSError, ValueError, KeyError, TypeError, OryonInputError) as e:
            raise OryonInputError(f"cannot read PointDSC config {path}: {e}") from None


def _conv(c_in: int, c_out: int) -> nn.Conv1d:
    return nn.Conv1d(c_in, c_out, kernel_size=1, bias=True)


class NonLocalBlock(nn.Module):
    """Feature attention modulated by spatial compatibility; residual update of (B, C, N) features."""

    def __init__(self, channels: int):
        super().__init__()
        half = channels // 2
        self.fc_message = nn.Sequential(
            _conv(channels, half), nn.BatchNorm1d(half), nn.ReLU(),
            _conv(half, half), nn.BatchNorm1d(half), nn.ReLU(),
            _conv(half, channels),
        )
        self.projection_q = _conv(channels, channels)
        self.projection_k = _conv(channels, channels)
        self.projection_v = _conv(channels, channels)

    def forward(self, feat: torch.Tensor, compatibility: torch.Tensor) -> torch.Tensor:
        """feat: (B, C, N); compatibility: (B, N, N) spatial consistency beta -> (B, C, N)."""
        q, k, v = self.projection_q(feat), self.projection_k(feat), self.projection_v(feat)
        similarity = torch.einsum("bco,bci->boi", q, k) / feat.shape[1] ** 0.5
        attention = torch.softmax(compatibility * similarity, dim=-1)
        message = torch.einsum("boi,bci->bco", attention, v)
        return feat + self.fc_message(message)


class CorrespondenceEncoder(nn.Module):
    """(B, in_dim, N) correspondences + (B, N, N) compatibility -> (B, C, N) features."""

    def __init__(self, in_dim: int, num_layers: int, channels: int):
        super().__init__()
        self.num_layers = num_layers
        self.layer0 = _conv(in_dim, channels)
        self.blocks = nn.ModuleDict()
        for i in range(num_layers):
            self.blocks[f"PointCN_layer_{i}"] = nn.Sequential(_conv(channels, channels), nn.BatchNorm1d(channels),
                                                              nn.ReLU())
            self.blocks[f"NonLocal_layer_{i}"] = NonLocalBlock(channels)

    def forward(self, corr: torch.Tensor, compatibility: torch.Tensor) -> torch.Tensor:
        feat = self.layer0(corr)
        for i in range(self.num_layers):
            feat = self.blocks[f"PointCN_layer_{i}"](feat)
            feat = self.blocks[f"NonLocal_layer_{i}"](feat, compatibility)
        return feat


def pairwise_distances(x: torch.Tensor, by_norm: bool = True) -> torch.Tensor:
    """(..., N, 3) points -> (..., N, N) Euclidean distances from explicit differences.

    The reference takes torch.norm for the whole set and sqrt(sum of squares) inside each seed's
    neighbourhood; they differ in the last bit, and the network amplifies that into different
    neighbour sets, so we compute each the same way (by_norm=False for the neighbourhoods).
    """
    diff = x[..., :, None, :] - x[..., None, :, :]
    return torch.norm(diff, dim=-1) if by_norm else (diff ** 2).sum(-1) ** 0.5


def spatial_compatibility(src: torch.Tensor, tgt: torch.Tensor, sigma: torch.Tensor,
                          by_norm: bool = True) -> torch.Tensor:
    """(..., N, 3) x 2 -> (..., N, N) beta = max(0, 1 - (|p_i - p_j| - |q_i - q_j|)^2 / sigma^2)."""
    d = pairwise_distances(src, by_norm) - pairwise_distances(tgt, by_norm)
    return torch.clamp(1.0 - d ** 2 / sigma ** 2, min=0)


def weighted_rigid_fit(src: torch.Tensor, tgt: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Batched weighted Kabsch: (B, N, 3) x 2 and (B, N) weights -> (B, 4, 4) T with tgt ~ T(src)."""
    w = weights[..., None]
    total = weights.sum(1, keepdim=True)[..., None] + 1e-6
    mu_src, mu_tgt = (src * w).sum(1, keepdim=True) / total, (tgt * w).sum(1, keepdim=True) / total
    H = (src - mu_src).transpose(1, 2) @ torch.diag_embed(weights) @ (tgt - mu_tgt)
    U, _, V = torch.svd(H.cpu())
    U, V = U.to(src.device), V.to(src.device)
    D = torch.eye(3, device=src.device).repeat(len(H), 1, 1)
    D[:, 2, 2] = torch.det(V @ U.transpose(1, 2))
    R = V @ D @ U.transpose(1, 2)
    T = torch.eye(4, device=src.device).repeat(len(H), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3:] = mu_tgt.transpose(1, 2) - R @ mu_src.transpose(1, 2)
    return T


def apply_transform(T: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) transforms applied to (B, N, 3) points."""
    return (T[:, :3, :3] @ pts.transpose(1, 2) + T[:, :3, 3:]).transpose(1, 2)


class PointDSC(nn.Module):
    """The PointDSC network in inference (`testing`) mode; batch size 1, as the reference supports."""

    def __init__(self, cfg: PointDSCConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or PointDSCConfig()
        self.sigma = nn.Parameter(torch.tensor([1.0]), requires_grad=False)  # feature-similarity scale, learned
        self.sigma_spat = nn.Parameter(torch.tensor([cfg.sigma_d]), requires_grad=False)
        self.encoder = CorrespondenceEncoder(cfg.in_dim, cfg.num_layers, cfg.num_channels)
        self.classification = nn.Sequential(_conv(cfg.num_channels, 32), nn.ReLU(), _conv(32, 32), nn.ReLU(),
                                            _conv(32, 1))

    def select_seeds(self, src_dist: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        """(1, N, N) anchor distances, (1, N) confidences -> (1, S) seed indices: local maxima within
        nms_radius, best first, S = int(N * ratio) (non-maxima score 0 and may fill up the list)."""
        beats_or_far = (scores.T >= scores) | (src_dist[0] >= self.cfg.nms_radius)
        is_local_max = beats_or_far.min(-1)[0].float()
        count = int(scores.shape[1] * self.cfg.ratio)
        return torch.argsort(scores * is_local_max, dim=1, descending=True)[:, :count]

    def leading_eigenvector(self, M: torch.Tensor) -> torch.Tensor:
        """Power iteration on (B, K, K) -> (B, K), stopping early once the whole batch has converged."""
        v = torch.ones_like(M[:, :, :1])
        previous = v
        for _ in range(self.cfg.num_iterations):
            v = torch.bmm(M, v)
            v = v / (torch.norm(v, dim=1, keepdim=True) + 1e-6)
            if torch.allclose(v, previous):
                break
            previous = v
        return v.squeeze(-1)

    def seed_hypotheses(self, seeds: torch.Tensor, feats: torch.Tensor, src: torch.Tensor,
                        tgt: torch.Tensor) -> torch.Tensor:
        """One (4, 4) hypothesis per seed from its k nearest neighbours in feature space -> (1, S, 4, 4).

        feats: (1, N, C) unit features; src, tgt: (1, N, 3) metres.
        """
        num_corr, channels = feats.shape[1], feats.shape[2]
        k = min(self.cfg.k, num_corr - 1)
        feature_dist = 2 - 2 * feats @ feats.transpose(1, 2)
        neighbours = feature_dist.topk(k=k + 1, dim=-1, largest=False)[1][:, :, 1:]   # self excluded
        neighbours = neighbours.gather(1, seeds[:, :, None].expand(-1, -1, k)).reshape(1, -1)  # (1, S*k)

        def gather(x: torch.Tensor) -> torch.Tensor:   # (1, N, D) -> (S, k, D)
            return x.gather(1, neighbours[:, :, None].expand(-1, -1, x.shape[2])).reshape(-1, k, x.shape[2])

        f, p, q = gather(feats), gather(src), gather(tgt)
        feature_consistency = torch.clamp(1 - (1 - f @ f.transpose(1, 2)) / self.sigma ** 2, min=0)
        consistency = feature_consistency * spatial_compatibility(p, q, self.sigma_spat, by_norm=False)
        consistency[:, torch.arange(k), torch.arange(k)] = 0
        weights = self.leading_eigenvector(consistency)
        weights = weights / (weights.sum(-1, keepdim=True) + 1e-6)
        return weighted_rigid_fit(p, q, weights)[None]

    def refine(self, T: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
        """Reweighted least squares on the inliers of (1, 4, 4) T until their count stops changing."""
        threshold, previous = self.cfg.inlier_threshold, 0
        for _ in range(self.cfg.refine_iterations):
            dist = torch.norm(apply_transform(T, src) - tgt, dim=-1)
            inliers = (dist < threshold)[0]
            count = int(inliers.sum())
            if abs(count - previous) < 1:
                break
            previous = count
            T = weighted_rigid_fit(src[:, inliers], tgt[:, inliers], (1 / (1 + (dist / threshold) ** 2))[:, inliers])
        return T

    def forward(self, corr_pos: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor) -> dict[str, torch.Tensor]:
        """corr_pos: (1, N, 6) centred correspondences; src, tgt: (1, N, 3) metres.

        Returns `final_trans` (1, 4, 4) and the intermediates `features` (1, N, C), `confidence` (1, N),
        `seeds` (1, S), `seed_trans` (1, S, 4, 4), `initial_trans` (1, 4, 4) (before refinement).
        """
        if corr_pos.shape[0] != 1:
            raise OryonInputError("PointDSC runs on one correspondence set at a time")
        with torch.no_grad():
            src_dist = pairwise_distances(src)
            compatibility = spatial_compatibility(src, tgt, self.sigma_spat)
            features = self.encoder(corr_pos.transpose(1, 2), compatibility).transpose(1, 2)
            unit_features = F.normalize(features, p=2, dim=-1)
            scores = self.classification(features.transpose(1, 2)).squeeze(1)
            seeds = self.select_seeds(src_dist, scores)
            seed_trans = self.seed_hypotheses(seeds, unit_features, src, tgt)
            moved = torch.einsum("bsij,bnj->bsni", seed_trans[:, :, :3, :3], src) + seed_trans[:, :, None, :3, 3]
            fitness = (torch.norm(moved - tgt[:, None], dim=-1) < self.cfg.inlier_threshold).float().mean(-1)
            initial = seed_trans[:, int(fitness.argmax(1)[0])]
            final = self.refine(initial, src, tgt)
        return {"features": features, "confidence": scores, "seeds": seeds, "seed_trans": seed_trans,
                "initial_trans": initial, "final_trans": final}


def _release_files(path: Path) -> tuple[Path, Path]:
    """(weights, config.json) from the weights file itself (config.json beside it or one folder up) or a
    folder holding the release (`snapshot/PointDSC_3DMatch_release/`) anywhere below, such as the
    unzipped `pretrained_models.zip` of the Oryon authors."""
    if path.is_file():
        for config in (path.parent / "config.json", path.parent.parent / "config.json"):
            if config.is_file():
                return path, config
        raise OryonInputError(f"no config.json beside the PointDSC weights {path} (or one folder up)")
    if path.is_dir():  # the release folder anywhere below (3DMatch first: the one the authors use)
        releases = [c.parent for c in sorted(path.rglob("config.json")) if (c.parent / "models" / "model_best.pkl").is_file()]
        releases.sort(key=lambda r: "3DMatch" not in r.name)
        if releases:
            return releases[0] / "models" / "model_best.pkl", releases[0] / "config.json"
    raise OryonInputError(f"no PointDSC release (config.json + models/model_best.pkl) found under {path}")


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file
        return load_file(str(path))
    try:  # weights_only: tensors and plain containers only, never arbitrary objects
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling problem is a bad file for the user
        raise OryonInputError(f"cannot load PointDSC weights {path} safely: {str(e).splitlines()[0]}") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise OryonInputError(f"{path} does not hold a PointDSC state dict")
    return {k.removeprefix("module."): v for k, v in state.items()}


def load_pointdsc(weights: str | Path) -> PointDSC:
    """The released PointDSC (eval mode) from a weights file or release folder; key or shape mismatches
    are one clear error (the Oryon authors load with strict=False, which would hide them)."""
    weights_path, config_path = _release_files(Path(weights).expanduser())
    net = PointDSC(PointDSCConfig.from_release_json(config_path))
    state = _read_state_dict(weights_path)
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or wrong:
        parts = [f"{label}: {', '.join(keys[:5])}{' ...' if len(keys) > 5 else ''} ({len(keys)})"
                 for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)) if keys]
        raise OryonInputError(f"PointDSC weights {weights_path} do not fit {config_path.name}: {'; '.join(parts)}")
    net.load_state_dict(state)
    return net.eval()


def random_pointdsc(seed: int = 0, cfg: PointDSCConfig | None = None) -> PointDSC:
    """PointDSC with seeded random weights (tests, end-to-end checks): its poses mean nothing."""
    torch.manual_seed(seed)
    net = PointDSC(cfg)
    for m in net.modules():  # the reference's initialisation
        if isinstance(m, nn.Conv1d):
            nn.init.xavier_normal_(m.weight, gain=1)
    return net.eval()


@functools.lru_cache(maxsize=2)
def _cached_net(weights: str | None, random_seed: int | None) -> PointDSC:
    if weights:
        return load_pointdsc(weights)
    return random_pointdsc(random_seed or 0)


def get_pointdsc(weights: str | None, allow_random: bool, seed: int = 0) -> PointDSC:
    """The network for `registration.solver=pointdsc`: loaded once per weights path."""
    if not weights and not allow_random:
        raise OryonInputError(
            "the pointdsc solver needs the released weights: --set registration.pointdsc_weights=PATH "
            "(model_best.pkl with its config.json, or the unzipped pretrained_models folder); "
            "--set registration.pointdsc_random_weights=true runs random weights (meaningless poses)")
    return _cached_net(str(weights) if weights else None, None if weights else seed)


def pointdsc_registration(P_a: np.ndarray, P_q: np.ndarray, net: PointDSC, threshold: float = 10.0,
                          saturation: int = 50) -> RegistrationResult:
    """T_aq from (M, 3) correspondences in mm, as the Oryon authors run PointDSC (metres, centred
    `corr_pos`, testing mode -> final_trans). Inliers: residual < threshold (mm) under that pose."""
    P_a, P_q = check_correspondences(P_a, P_q)
    if (fail := too_few(P_a)) is not None:
        return fail
    if int(len(P_a) * net.cfg.ratio) < 1:  # PointDSC seeds ratio x N correspondences: none below 1 / ratio
        return RegistrationResult.failure(
            f"too few correspondences for PointDSC ({len(P_a)} < {int(np.ceil(1 / net.cfg.ratio))})", len(P_a))
    src = torch.from_numpy(P_a / MM_PER_M).float()
    tgt = torch.from_numpy(P_q / MM_PER_M).float()
    corr = torch.cat([src, tgt], dim=-1)
    corr = corr - corr.mean(0)
    device = next(net.parameters()).device
    T = net(corr[None].to(device), src[None].to(device), tgt[None].to(device))["final_trans"][0].cpu().double().numpy()
    if not np.all(np.isfinite(T)):
        return RegistrationResult.failure("PointDSC returned a non-finite pose", len(P_a))
    T[:3, 3] *= MM_PER_M
    inliers = residuals(T, P_a, P_q) < threshold
    if inliers.sum() < MIN_CORRESPONDENCES:
        return RegistrationResult.failure(
            f"no consistent hypothesis ({int(inliers.sum())} inliers < {MIN_CORRESPONDENCES})", len(P_a))
    return RegistrationResult(T, inliers, confidence(inliers, saturation), None)


__all__ = ["PointDSC", "PointDSCConfig", "load_pointdsc", "random_pointdsc", "get_pointdsc",
           "pointdsc_registration"]
