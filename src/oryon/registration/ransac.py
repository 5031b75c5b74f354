"""RANSAC + Kabsch: the paper's ablation baseline (Tab. ablation_arch, row 4).

Minimal 3-point samples, a Kabsch fit per sample, the hypothesis with the best truncated (MSAC) score wins and is
refit on its inliers. Sampling stops early once `success_prob` of having drawn an all-inlier sample is reached.
"""
from __future__ import annotations

import numpy as np

from oryon.geometry import kabsch
from oryon.registration.result import (
    RegistrationResult,
    distinct_best,
    check_correspondences,
    finish,
    residuals,
    too_few,
    truncated_score,
)

_CHUNK = 2048


def _samples(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """Up to (count, 3) indices, distinct per row (rows that repeat an index are dropped)."""
    idx = rng.integers(0, n, (count, 3))
    return idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])]


def _non_degenerate(P: np.ndarray, idx: np.ndarray, min_area: float) -> np.ndarray:
    """(count,) bool: the sample's triangle is not (nearly) collinear, so Kabsch is well posed."""
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1) > min_area


def _edges_agree(P_a: np.ndarray, P_q: np.ndarray, idx: np.ndarray, ratio: float) -> np.ndarray:
    """(count,) bool: every side of the sample's triangle has about the same length in A and Q (a rigid
    motion keeps lengths), so most outlier samples are dropped before any fit (Open3D's edge checker)."""
    pairs = ((0, 1), (1, 2), (0, 2))
    ok = np.ones(len(idx), dtype=bool)
    for i, j in pairs:
        la = np.linalg.norm(P_a[idx[:, i]] - P_a[idx[:, j]], axis=1)
        lq = np.linalg.norm(P_q[idx[:, i]] - P_q[idx[:, j]], axis=1)
        ok &= np.minimum(la, lq) >= ratio * np.maximum(la, lq)
    return ok


def ransac_kabsch(
    P_a: np.ndarray,
    P_q: np.ndarray,
    threshold: float = 10.0,
    iterations: int = 5000,
    seed: int = 0,
    success_prob: float = 0.999,
    saturation: int = 50,
    num_hypotheses: int = 1,
    edge_ratio: float = 0.9,
) -> RegistrationResult:
    """Robust rigid registration P_q ~ T P_a by RANSAC over 3-point Kabsch fits.

    Args:
        P_a, P_q: (M, 3) corresponding points in mm.
        threshold: inlier distance in mm.
        iterations: maximum number of samples.
        seed: random seed (results are deterministic for a seed).
        success_prob: stop early when an all-inlier sample was drawn with this probability.
        saturation: inlier count at which the count term of the confidence saturates.
        num_hypotheses: how many of the best samples to return (`RegistrationResult.hypotheses`).
        edge_ratio: samples whose triangle sides differ between A and Q by more than this ratio are
            skipped (0 keeps every sample).
    """
    P_a, P_q = check_correspondences(P_a, P_q)
    if (fail := too_few(P_a)) is not None:
        return fail
    rng = np.random.default_rng(seed)
    n = len(P_a)
    best_Ts, best_scores, best_count, drawn = np.zeros((0, 4, 4)), np.zeros(0), 0, 0
    any_shaped = False
    while drawn < iterations:
        count = min(_CHUNK, iterations - drawn)
        idx = _samples(rng, n, count)
        drawn += count
        shaped = _non_degenerate(P_a, idx, 0.5 * threshold**2)
        any_shaped |= bool(shaped.any())
        idx = idx[shaped & _edges_agree(P_a, P_q, idx, edge_ratio)]
        if len(idx) == 0:
            continue
        Ts = kabsch(P_a[idx], P_q[idx])
        r = residuals(Ts, P_a, P_q)
        scores = truncated_score(r, threshold)
        # keep the num_hypotheses best samples so far (ties: the earlier sample first)
        pool_Ts, pool_scores = np.concatenate([best_Ts, Ts]), np.concatenate([best_scores, scores])
        top = distinct_best(pool_Ts, pool_scores, P_a, threshold, num_hypotheses)
        best_Ts, best_scores = pool_Ts[top], pool_scores[top]
        best_count = max(best_count, int((r < threshold).sum(1).max()))
        # Standard adaptive stopping: samples needed for an all-inlier draw at the best inlier ratio so far.
        # w = 0: not one fit of a whole chunk has an inlier, so the matches hold no pose to find: stop too.
        w = best_count / n
        if w >= 1.0 or w == 0.0 or drawn >= np.log(1 - success_prob) / np.log(max(1 - w**3, 1e-12)):
            break
    if len(best_Ts) == 0:
        if not any_shaped:
            return RegistrationResult.failure("all samples degenerate (collinear points)", n)
        return RegistrationResult.failure("no consistent sample: the matched shapes disagree in every sampled "
                                          "triangle (the masks may lie on different objects)", n)
    return finish(best_Ts, P_a, P_q, threshold, saturation)
