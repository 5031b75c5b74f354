"""SIFT baseline (paper, Tab. 1 "SIFT + PointDSC") in two modes.

- `ratio` (ours): keypoints detected inside the dilated mask prior, L2 2-NN with Lowe's ratio test,
  the best `max_matches` by ratio.
- `paper` (as the Oryon authors ran it, `scripts/evaluation/sift_*.py`): OpenCV SIFT on the whole gray
  image, keypoints (truncated to integer pixels) kept where the mask is on, each anchor keypoint's
  nearest query keypoint by d = 0.5 (1 - cos), kept if d < 0.25, no ratio test; then exactly
  `max_matches` of them drawn uniformly (with replacement when fewer, as their `torch_sample_select`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from oryon.baselines import Matcher, dilate_mask
from oryon.matching import Matches
from oryon.settings import setting, validate_settings

SIFT_MODES = ("ratio", "paper")


@dataclass
class SiftConfig:
    mode: str = setting("ratio", choices=SIFT_MODES)  # "ratio" (ours) or "paper" (the authors' baseline)
    ratio: float = setting(0.8, gt=0.0, le=1.0)       # Lowe's ratio test (ratio mode)
    max_matches: int = setting(500, ge=1)             # as Oryon's C
    mask_dilation: int = setting(5, ge=0)             # px the prior is grown by, so keypoints on the object border survive (ratio mode)
    max_keypoints: int = setting(0, ge=0)             # 0 = all
    cosine_threshold: float = setting(0.25, gt=0.0, le=1.0)  # paper mode: keep matches with 0.5 (1 - cos) below this
    seed: int = setting(0, ge=0)                      # paper mode: the draw of max_matches matches

    def __post_init__(self) -> None:
        validate_settings(self)


class SiftMatcher(Matcher):
    """OpenCV SIFT matching in `cfg.mode`; scores = 1 - d1 / d2 (ratio) or 1 - cosine distance (paper)."""

    name = "sift"

    def __init__(self, cfg: SiftConfig | None = None):
        self.cfg = cfg or SiftConfig()
        self.sift = cv2.SIFT_create(nfeatures=self.cfg.max_keypoints)
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)

    def detect(self, rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, 2) keypoints (u, v) inside the dilated mask and their (N, 128) descriptors."""
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        prior = dilate_mask(mask, self.cfg.mask_dilation).astype(np.uint8) * 255
        kps, desc = self.sift.detectAndCompute(gray, prior)
        return np.array([kp.pt for kp in kps], dtype=np.float64).reshape(-1, 2), desc

    def detect_paper(self, rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints on the whole image, truncated to integer (u, v), kept where the mask is on."""
        # The authors load RGB with PIL and convert with COLOR_BGR2GRAY: the same swap here.
        gray = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY)
        kps, desc = self.sift.detectAndCompute(gray, None)
        uv = np.array([kp.pt for kp in kps], dtype=np.float64).reshape(-1, 2).astype(np.int64).astype(np.float64)
        if desc is None or len(uv) == 0:
            return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
        keep = mask[uv[:, 1].astype(np.int64), uv[:, 0].astype(np.int64)]
        return uv[keep], desc[keep]

    def _match(self, rgb_a, rgb_q, mask_a, mask_q, gt_uv) -> Matches:
        if self.cfg.mode == "paper":
            return self._match_paper(rgb_a, rgb_q, mask_a, mask_q)
        uv_a, desc_a = self.detect(rgb_a, mask_a)
        uv_q, desc_q = self.detect(rgb_q, mask_q)
        if len(uv_a) == 0 or len(uv_q) < 2:
            return Matches.empty()
        pairs = [p for p in self.matcher.knnMatch(desc_a, desc_q, k=2) if len(p) == 2]
        ia = np.array([p[0].queryIdx for p in pairs], dtype=np.int64)
        iq = np.array([p[0].trainIdx for p in pairs], dtype=np.int64)
        ratio = np.array([p[0].distance / max(p[1].distance, 1e-12) for p in pairs])
        good = ratio < self.cfg.ratio
        return Matches(uv_a[ia[good]], uv_q[iq[good]], 1.0 - ratio[good]).top(self.cfg.max_matches)

    def _match_paper(self, rgb_a, rgb_q, mask_a, mask_q) -> Matches:
        uv_a, desc_a = self.detect_paper(rgb_a, mask_a)
        uv_q, desc_q = self.detect_paper(rgb_q, mask_q)
        if len(uv_a) == 0 or len(uv_q) == 0:
            return Matches.empty()
        unit_a = desc_a / np.maximum(np.linalg.norm(desc_a, axis=1, keepdims=True), 1e-8)
        unit_q = desc_q / np.maximum(np.linalg.norm(desc_q, axis=1, keepdims=True), 1e-8)
        dist = 0.5 * (1.0 - unit_a @ unit_q.T)                     # (Na, Nq) cosine distance in 0..1
        nearest = dist.argmin(1)
        best = dist[np.arange(len(uv_a)), nearest]
        valid = np.nonzero(best < self.cfg.cosine_threshold)[0]
        if len(valid) == 0:
            return Matches.empty()
        rng = np.random.default_rng(self.cfg.seed)
        n = self.cfg.max_matches
        pick = valid[rng.choice(len(valid), n, replace=len(valid) < n)]
        return Matches(uv_a[pick], uv_q[nearest[pick]], 1.0 - best[pick])
