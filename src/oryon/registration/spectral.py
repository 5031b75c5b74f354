"""Training-free spatial-consistency registration (PointDSC / SC2-PCR style).

Rigid motions preserve distances, so two inlier correspondences (i, j) satisfy
|p_i - p_j| ~ |q_i - q_j|. With d_ij = | |p_i - p_j| - |q_i - q_j| |:
- soft compatibility (PointDSC): S_ij = max(0, 1 - d_ij^2 / sigma^2), sigma = inlier threshold;
- hard compatibility: H_ij = [d_ij < sigma];
- second-order consistency (SC2-PCR): SC2 = H * (H @ H), i.e. the number of correspondences compatible
  with both i and j, among compatible pairs only. Outliers are rarely compatible with many common
  correspondences, so SC2 separates inliers far better than first-order compatibility.
Seeds are peaks (non-maximum suppression in anchor space) of the leading eigenvector of SC2 (spectral
matching). Each seed grows a consensus set in two stages (top-k1 by SC2 with the seed, then top-k2 by the
local SC2 of that set); a Kabsch fit weighted by the set's local spectral scores gives one hypothesis.
The hypothesis with the best truncated (MSAC) score over all correspondences wins and is refit on its inliers.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

from oryon.geometry import kabsch
from oryon.registration.result import (
    MIN_CORRESPONDENCES,
    RegistrationResult,
    check_correspondences,
    finish,
    ranked_hypotheses,
    too_few,
)


def leading_eigenvector(M: np.ndarray, iterations: int = 50, tol: float = 1e-6) -> np.ndarray:
    """Power iteration on a symmetric non-negative (N, N) matrix; (N,) non-negative unit vector (0 if M = 0)."""
    v = np.full(len(M), 1.0 / np.sqrt(max(len(M), 1)), dtype=M.dtype)
    for _ in range(iterations):
        w = M @ v
        norm = np.linalg.norm(w)
        if norm == 0:
            return w
        w /= norm
        if np.linalg.norm(w - v) < tol:
            return w
        v = w
    return v


def _second_order(H: np.ndarray) -> np.ndarray:
    return H * (H @ H)


def _select_seeds(score: np.ndarray, D_a: np.ndarray, radius: float, count: int) -> np.ndarray:
    """Indices of the `count` best local maxima of score within `radius` (mm) in anchor space."""
    neighbour_max = np.where(D_a < radius, score[None, :], -np.inf).max(1)
    peaks = np.nonzero((score >= neighbour_max) & (score > 0))[0]
    return peaks[np.argsort(-score[peaks], kind="stable")][:count]


def _seed_hypothesis(
    seed: int, H: np.ndarray, SC2: np.ndarray, S: np.ndarray, P_a: np.ndarray, P_q: np.ndarray, k1: int, k2: int
) -> np.ndarray | None:
    """(4, 4) hypothesis from the seed's two-stage consensus set, or None when the set is too small."""
    cand = np.nonzero(H[seed] & (SC2[seed] > 0))[0]
    stage1 = np.concatenate([[seed], cand[np.argsort(-SC2[seed, cand], kind="stable")][: k1 - 1]])
    local_sc2 = _second_order(H[np.ix_(stage1, stage1)].astype(np.float32))[0]
    order = np.argsort(-local_sc2[1:], kind="stable")[: k2 - 1] + 1
    members = stage1[np.concatenate([[0], order[local_sc2[order] > 0]])]
    if len(members) < MIN_CORRESPONDENCES:
        return None
    weights = leading_eigenvector(S[np.ix_(members, members)] + np.eye(len(members)))
    return kabsch(P_a[members], P_q[members], weights)


def spectral_registration(
    P_a: np.ndarray,
    P_q: np.ndarray,
    threshold: float = 10.0,
    seed_ratio: float = 0.2,
    min_seeds: int = 10,
    max_seeds: int = 100,
    k1: int = 30,
    k2: int = 20,
    saturation: int = 50,
    num_hypotheses: int = 1,
) -> RegistrationResult:
    """Robust rigid registration P_q ~ T P_a by spatial consistency (no sampling, deterministic).

    Args:
        P_a, P_q: (M, 3) corresponding points in mm.
        threshold: inlier distance and compatibility scale sigma, in mm.
        seed_ratio, min_seeds, max_seeds: number of seeds = clip(seed_ratio * M, min_seeds, max_seeds).
        k1, k2: consensus set sizes of the two stages (seed included).
        saturation: inlier count at which the count term of the confidence saturates.
        num_hypotheses: how many of the best seed hypotheses to return (`RegistrationResult.hypotheses`).
    """
    P_a, P_q = check_correspondences(P_a, P_q)
    if (fail := too_few(P_a)) is not None:
        return fail
    n = len(P_a)
    D_a = cdist(P_a, P_a)
    d = np.abs(D_a - cdist(P_q, P_q))
    H = d < threshold
    np.fill_diagonal(H, False)
    S = np.clip(1.0 - (d / threshold) ** 2, 0.0, None)
    np.fill_diagonal(S, 0.0)
    SC2 = _second_order(H.astype(np.float32))

    num_seeds = int(np.clip(round(seed_ratio * n), min_seeds, max_seeds))
    seeds = _select_seeds(leading_eigenvector(SC2), D_a, threshold, num_seeds)
    hypotheses = [T for s in seeds if (T := _seed_hypothesis(s, H, SC2, S, P_a, P_q, k1, k2)) is not None]
    if not hypotheses:
        return RegistrationResult.failure("no spatially consistent correspondences", n)
    Ts = np.stack(hypotheses)
    return finish(ranked_hypotheses(Ts, P_a, P_q, threshold, num_hypotheses), P_a, P_q, threshold, saturation)
