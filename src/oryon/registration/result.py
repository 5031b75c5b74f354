"""The registration result and the steps every solver shares: input checks, inlier tests, refits, confidence."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oryon.errors import OryonInputError
from oryon.geometry import kabsch, transform_points

MIN_CORRESPONDENCES = 3


@dataclass
class RegistrationResult:
    """T: (4, 4) T_aq in mm or None on failure; inliers: (M,) bool; confidence in 0..1; reason on failure.

    hypotheses: (S, 4, 4) the solver's best candidate poses (T first), each refit on its inliers, for a
        verification step to choose from; None when the solver gave only T.
    """

    T: np.ndarray | None
    inliers: np.ndarray
    confidence: float
    reason: str | None = None
    hypotheses: np.ndarray | None = None

    @property
    def success(self) -> bool:
        return self.T is not None

    @classmethod
    def failure(cls, reason: str, num_correspondences: int) -> "RegistrationResult":
        return cls(None, np.zeros(num_correspondences, dtype=bool), 0.0, reason)


def check_correspondences(P_a: np.ndarray, P_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate (M, 3) corresponding point arrays; returns float64 copies."""
    P_a, P_q = np.asarray(P_a, dtype=np.float64), np.asarray(P_q, dtype=np.float64)
    if P_a.ndim != 2 or P_a.shape[1:] != (3,) or P_q.shape != P_a.shape:
        raise OryonInputError(f"correspondences must be two (M, 3) arrays, got {P_a.shape} and {P_q.shape}")
    if not (np.all(np.isfinite(P_a)) and np.all(np.isfinite(P_q))):
        raise OryonInputError("correspondences contain NaN or infinite values")
    return P_a, P_q


def too_few(P_a: np.ndarray) -> RegistrationResult | None:
    """A failure result when fewer than 3 correspondences are given, else None."""
    if len(P_a) < MIN_CORRESPONDENCES:
        return RegistrationResult.failure(
            f"too few correspondences ({len(P_a)} < {MIN_CORRESPONDENCES})", len(P_a)
        )
    return None


def residuals(T: np.ndarray, P_a: np.ndarray, P_q: np.ndarray) -> np.ndarray:
    """(M,) distances |T(P_a) - P_q| in mm for one pose (4, 4); (S, M) for S hypotheses (S, 4, 4)."""
    return np.linalg.norm(transform_points(T, P_a) - P_q, axis=-1)


def truncated_score(r: np.ndarray, threshold: float) -> np.ndarray:
    """MSAC-style score sum(max(0, 1 - (r / threshold)^2)) over the last axis: rewards inliers and their
    precision, so among hypotheses with similar inlier counts the most accurate one wins."""
    return np.clip(1.0 - (r / threshold) ** 2, 0.0, None).sum(-1)


def distinct_best(Ts: np.ndarray, scores: np.ndarray, P_a: np.ndarray, threshold: float,
                  count: int) -> np.ndarray:
    """Indices of up to `count` hypotheses (S, 4, 4), best score first, each differing from every better
    kept one by more than 5 degrees or by `threshold` mm at the centroid of P_a (M, 3): near-copies of one
    pose would crowd out the alternatives a verification step must see."""
    order = np.argsort(-scores, kind="stable")[: 16 * count]  # bounded work: near-copies come in bulk
    if count == 1:
        return order[:1]
    centre = P_a.mean(0)
    moved = np.einsum("sij,j->si", Ts[:, :3, :3], centre) + Ts[:, :3, 3]
    kept: list[int] = []
    for i in order:
        if kept:
            cos = (np.einsum("kij,ij->k", Ts[kept, :3, :3], Ts[i, :3, :3]) - 1) / 2
            if np.any((cos > np.cos(np.radians(5.0))) & (np.linalg.norm(moved[kept] - moved[i], axis=1) < threshold)):
                continue
        kept.append(int(i))
        if len(kept) == count:
            break
    return np.array(kept, dtype=np.int64)


def ranked_hypotheses(Ts: np.ndarray, P_a: np.ndarray, P_q: np.ndarray, threshold: float, count: int) -> np.ndarray:
    """The `count` best distinct of S hypotheses (S, 4, 4) by truncated score, best first."""
    scores = truncated_score(residuals(Ts, P_a, P_q), threshold)
    return Ts[distinct_best(Ts, scores, P_a, threshold, count)]


def refit(
    Ts: np.ndarray, P_a: np.ndarray, P_q: np.ndarray, threshold: float, iterations: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares refit of S hypotheses (S, 4, 4) on their inliers until the inlier set stops changing.

    A refit is only accepted if it raises the truncated score, so each result is never worse than its
    hypothesis. Returns the (S, 4, 4) transforms and their (S, M) bool inliers.
    """
    Ts = np.array(Ts, dtype=np.float64)
    r = residuals(Ts, P_a, P_q)
    scores, inliers = truncated_score(r, threshold), r < threshold
    active = np.arange(len(Ts))
    for _ in range(iterations):
        active = active[inliers[active].sum(1) >= MIN_CORRESPONDENCES]
        if len(active) == 0:
            break
        shape = (len(active),) + P_a.shape
        T_new = kabsch(np.broadcast_to(P_a, shape), np.broadcast_to(P_q, shape), inliers[active].astype(np.float64))
        r = residuals(T_new, P_a, P_q)
        new_scores, new_inliers = truncated_score(r, threshold), r < threshold
        better = new_scores > scores[active]
        stable = np.all(new_inliers == inliers[active], axis=1)
        accepted = active[better]
        Ts[accepted], scores[accepted], inliers[accepted] = T_new[better], new_scores[better], new_inliers[better]
        active = accepted[~stable[better]]
    return Ts, inliers


def confidence(inliers: np.ndarray, saturation: int) -> float:
    """Geometric mean of the inlier ratio and min(1, #inliers / saturation): both must be high."""
    n = int(inliers.sum())
    if len(inliers) == 0 or n == 0:
        return 0.0
    return float(np.sqrt(n / len(inliers) * min(1.0, n / saturation)))


def finish(
    Ts: np.ndarray, P_a: np.ndarray, P_q: np.ndarray, threshold: float, saturation: int
) -> RegistrationResult:
    """Refit ranked hypotheses (S, 4, 4), best first, and wrap the winner; fewer than 3 inliers is a
    failure. With S > 1 the refit runners-up come along as `hypotheses` for verification."""
    refits, refit_inliers = refit(Ts, P_a, P_q, threshold)
    T, inliers = refits[0], refit_inliers[0]
    alternatives = refits[refit_inliers.sum(1) >= MIN_CORRESPONDENCES]
    alternatives = alternatives if len(alternatives) else T[None]
    if inliers.sum() < MIN_CORRESPONDENCES:
        return RegistrationResult.failure(
            f"no consistent hypothesis ({int(inliers.sum())} inliers < {MIN_CORRESPONDENCES})", len(P_a)
        )
    # Inliers on a line leave the rotation about it free: RMS spread off the main axis must be real.
    spread = np.linalg.svd(P_a[inliers] - P_a[inliers].mean(0), compute_uv=False)[1] / np.sqrt(inliers.sum())
    if spread < 0.1 * threshold:
        return RegistrationResult.failure(f"degenerate inliers (collinear, spread {spread:.2f} mm)", len(P_a))
    return RegistrationResult(T, inliers, confidence(inliers, saturation), None,
                              alternatives if len(Ts) > 1 else None)
