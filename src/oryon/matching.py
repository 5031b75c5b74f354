"""Mask-filtered nearest-neighbour matching of dense features and lifting matches to 3D.

Paper, "Matching and registration": features inside the predicted masks are matched by nearest
neighbour from anchor A to query Q, pairs with dist = 0.5 (1 - cos) > mu_t = 0.25 are rejected and at
most C = 500 matches are kept; matched pixels are back-projected with depth and intrinsics.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oryon.descriptors import GeometricConfig
from oryon.errors import OryonInputError
from oryon.settings import setting, validate_settings
from oryon.geometry import backproject_pixels

DESCRIPTORS = ("visual", "geometric", "fused")


@dataclass
class Matches:
    """Pixel correspondences between two views, in the original image resolution.

    uv_a: (M, 2) float anchor pixels (u, v); uv_q: (M, 2) float query pixels; scores: (M,) higher = better.
    P_a, P_q: optional (M, 3) camera points in mm, for matches made between 3D points (shape descriptors):
        they are used as they are instead of being read back from depth at the pixels.
    spacing: optional sampling step (mm) of those points (the voxel): two views sample a surface at
        different places, so registration tolerances must not be tighter than this.
    """

    uv_a: np.ndarray
    uv_q: np.ndarray
    scores: np.ndarray
    P_a: np.ndarray | None = None
    P_q: np.ndarray | None = None
    spacing: float | None = None

    def __post_init__(self) -> None:
        self.uv_a = np.asarray(self.uv_a, dtype=np.float64).reshape(-1, 2)
        self.uv_q = np.asarray(self.uv_q, dtype=np.float64).reshape(-1, 2)
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if (self.P_a is None) != (self.P_q is None):
            raise OryonInputError("matches need 3D points in both views or in neither")
        if self.P_a is not None:
            self.P_a = np.asarray(self.P_a, dtype=np.float64).reshape(-1, 3)
            self.P_q = np.asarray(self.P_q, dtype=np.float64).reshape(-1, 3)
        lengths = {len(self.uv_a), len(self.uv_q), len(self.scores)} | (
            set() if self.P_a is None else {len(self.P_a), len(self.P_q)})
        if len(lengths) != 1:
            raise OryonInputError(
                f"matches need equal lengths, got uv_a {len(self.uv_a)}, uv_q {len(self.uv_q)}, "
                f"scores {len(self.scores)}"
            )

    def __len__(self) -> int:
        return len(self.scores)

    @classmethod
    def empty(cls) -> "Matches":
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))

    def subset(self, index: np.ndarray) -> "Matches":
        """Matches at a bool mask or integer index array."""
        if self.P_a is None:
            return Matches(self.uv_a[index], self.uv_q[index], self.scores[index])
        return Matches(self.uv_a[index], self.uv_q[index], self.scores[index], self.P_a[index], self.P_q[index],
                       self.spacing)

    def top(self, k: int) -> "Matches":
        """The k best-scoring matches, best first (stable for ties)."""
        order = np.argsort(-self.scores, kind="stable")[:k]
        return self.subset(order)


@dataclass
class MatchingConfig:
    """Paper defaults for visual matching: mu_t = 0.25 on dist = 0.5 (1 - cos), C = 500, one-way NN A -> Q.

    descriptor: "visual" (the paper: network features on the feature grid), "geometric" (FPFH of the masked
        object cloud; the default, chosen on the validation split, where it beat "fused" and "visual")
        or "fused" (both, at the cloud's points); see `oryon.descriptors`.
    geometric: settings of the point descriptors and of their matching.
    """

    max_dist: float = setting(0.25, ge=0.0, le=1.0)
    max_matches: int = setting(500, ge=1)
    mutual: bool = False
    descriptor: str = setting("geometric", choices=DESCRIPTORS)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)

    def __post_init__(self) -> None:
        validate_settings(self)


def _as_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor, without importing torch here
        x = x.detach().float().cpu().numpy()
    return np.asarray(x)


def _masked_features(feat, mask, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(D, h, w) features + (h, w) mask -> L2-normalised (C, D) float32 rows and their (C, 2) cells (x, y)."""
    feat, mask = _as_numpy(feat), _as_numpy(mask).astype(bool)
    if feat.ndim != 3:
        raise OryonInputError(f"{name} features must be (D, h, w), got shape {feat.shape}")
    if mask.shape != feat.shape[1:]:
        raise OryonInputError(f"{name} mask shape {mask.shape} differs from the feature grid {feat.shape[1:]}")
    y, x = np.nonzero(mask)
    rows = np.ascontiguousarray(feat[:, y, x].T, dtype=np.float32)
    if not np.all(np.isfinite(rows)):
        raise OryonInputError(f"{name} features contain NaN or infinite values")
    rows /= np.maximum(np.linalg.norm(rows, axis=1, keepdims=True), 1e-12)
    return rows, np.stack([x, y], axis=1)


def _cells_to_pixels(cells: np.ndarray, grid_hw: tuple[int, int], image_hw: tuple[int, int]) -> np.ndarray:
    """Feature-grid cells (x, y) -> pixel (u, v) of the cell centre: u = (x + 0.5) W / w - 0.5."""
    (h, w), (H, W) = grid_hw, image_hw
    scale = np.array([W / w, H / h])
    return (cells + 0.5) * scale - 0.5


def _nearest(queries: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact inner-product nearest neighbour of each query row in base: (cos (N,), index (N,))."""
    import faiss  # here, not at import: commands that never match (synth, stats) do not load it

    index = faiss.IndexFlatIP(base.shape[1])
    index.add(np.ascontiguousarray(base, dtype=np.float32))
    cos, idx = index.search(np.ascontiguousarray(queries, dtype=np.float32), 1)
    return cos[:, 0], idx[:, 0]


def nearest_neighbour_matches(fa: np.ndarray, fq: np.ndarray, max_dist: float,
                              mutual: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest neighbours of unit rows fa (N, D) among fq (K, D), kept where dist = 0.5 (1 - cos) <= max_dist
    (and, if mutual, where A is also Q's nearest neighbour). Returns anchor rows, query rows, scores 1 - dist."""
    cos, nn_q = _nearest(fa, fq)
    keep = 0.5 * (1.0 - cos) <= max_dist
    if mutual:
        _, nn_a = _nearest(fq, fa)
        keep &= nn_a[nn_q] == np.arange(len(fa))
    ia = np.nonzero(keep)[0]
    return ia, nn_q[ia], 1.0 - 0.5 * (1.0 - cos[ia].astype(np.float64))


def match_features(
    feat_a,
    feat_q,
    mask_a,
    mask_q,
    image_size_a: tuple[int, int],
    image_size_q: tuple[int, int],
    cfg: MatchingConfig | None = None,
) -> Matches:
    """Nearest-neighbour matches of the masked features of A in those of Q.

    Args:
        feat_a, feat_q: (D, h, w) and (D, h', w') features, numpy or torch.
        mask_a, mask_q: (h, w) and (h', w') bool masks on the feature grids.
        image_size_a, image_size_q: (H, W) of the original images, to map cells to pixels.
    Returns:
        Matches in original pixels, scores = 1 - dist (in [0, 1]), best first, at most cfg.max_matches.
    """
    cfg = cfg or MatchingConfig()
    fa, cells_a = _masked_features(feat_a, mask_a, "anchor")
    fq, cells_q = _masked_features(feat_q, mask_q, "query")
    if fa.shape[1] != fq.shape[1]:
        raise OryonInputError(f"feature dimensions differ: anchor {fa.shape[1]}, query {fq.shape[1]}")
    if len(fa) == 0 or len(fq) == 0:
        return Matches.empty()

    ia, iq, scores = nearest_neighbour_matches(fa, fq, cfg.max_dist, cfg.mutual)
    matches = Matches(
        _cells_to_pixels(cells_a[ia], np.shape(mask_a), tuple(image_size_a)),
        _cells_to_pixels(cells_q[iq], np.shape(mask_q), tuple(image_size_q)),
        scores,
    )
    return matches.top(cfg.max_matches)


def match_points(desc_a: np.ndarray, desc_q: np.ndarray, cloud_a, cloud_q, cfg: MatchingConfig | None = None) -> Matches:
    """Matches between two object clouds (`oryon.descriptors.ObjectCloud`) by their (N, D) / (K, D) unit
    point descriptors: nearest neighbours A -> Q (and Q -> A, if cfg.geometric.both_directions) under
    cfg.geometric's distance and mutual settings, best first, at most cfg.geometric.max_matches. The
    matches carry the clouds' 3D points and their pixels."""
    cfg = cfg or MatchingConfig()
    if len(desc_a) == 0 or len(desc_q) == 0:
        return Matches.empty()
    ia, iq, scores = nearest_neighbour_matches(desc_a, desc_q, cfg.geometric.max_dist, cfg.geometric.mutual)
    if cfg.geometric.both_directions:
        jq, ja, scores_qa = nearest_neighbour_matches(desc_q, desc_a, cfg.geometric.max_dist, cfg.geometric.mutual)
        new = ~np.isin(ja * len(desc_q) + jq, ia * len(desc_q) + iq)  # pairs A -> Q did not find already
        ia, iq = np.concatenate([ia, ja[new]]), np.concatenate([iq, jq[new]])
        scores = np.concatenate([scores, scores_qa[new]])
    matches = Matches(cloud_a.uv[ia], cloud_q.uv[iq], scores, cloud_a.points[ia], cloud_q.points[iq], cloud_a.voxel)
    return matches.top(cfg.geometric.max_matches)


def _check_depth_K(depth: np.ndarray, K: np.ndarray, name: str) -> None:
    if np.ndim(depth) != 2:
        raise OryonInputError(f"{name} depth must be (H, W), got shape {np.shape(depth)}")
    if np.shape(K) != (3, 3):
        raise OryonInputError(f"{name} intrinsics must be 3x3, got shape {np.shape(K)}")


def _valid_pixels(uv: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rounded (M, 2) int pixels (clipped) and (M,) bool: inside the image with depth > 0."""
    H, W = depth.shape
    px = np.rint(uv).astype(np.int64)
    inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    px = np.clip(px, 0, [W - 1, H - 1])
    return px, inside & (depth[px[:, 1], px[:, 0]] > 0)


def lift_matches(
    matches: Matches, depth_a: np.ndarray, K_a: np.ndarray, depth_q: np.ndarray, K_q: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-project matched pixels (rounded to the nearest pixel) with their depth.

    Matches that carry their own 3D points (`Matches.P_a`) are kept as they are.

    Returns:
        P_a, P_q: (K, 3) camera points in mm of the K = keep.sum() matches with valid depth in both views;
        keep: (M,) bool over the input matches.
    """
    _check_depth_K(depth_a, K_a, "anchor")
    _check_depth_K(depth_q, K_q, "query")
    if matches.P_a is not None:
        return matches.P_a, matches.P_q, np.ones(len(matches), dtype=bool)
    px_a, ok_a = _valid_pixels(matches.uv_a, depth_a)
    px_q, ok_q = _valid_pixels(matches.uv_q, depth_q)
    keep = ok_a & ok_q
    P_a = backproject_pixels(depth_a, np.asarray(K_a, dtype=np.float64), px_a[keep])
    P_q = backproject_pixels(depth_q, np.asarray(K_q, dtype=np.float64), px_q[keep])
    return P_a, P_q, keep
