"""Robust registration of 3D correspondences: T_aq with P_q ~ T_aq P_a (mm).

`register` dispatches to the spectral solver (default; the paper uses PointDSC, whose weights cannot be
had offline, so we use its training-free spatial-consistency core with SC2-PCR's second-order
consistency) or to RANSAC + Kabsch (the paper's ablation baseline), then optionally refines with ICP.

Confidence = sqrt(inlier ratio * min(1, #inliers / confidence_saturation)): a pose backed by few
inliers, or by a small share of the matches, is not trusted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oryon.errors import OryonInputError
from oryon.settings import setting, validate_settings
from oryon.registration.icp import icp_refine
from oryon.registration.ransac import ransac_kabsch
from oryon.registration.result import RegistrationResult, confidence, residuals
from oryon.registration.spectral import spectral_registration

SOLVERS = ("spectral", "ransac")


@dataclass
class RegistrationConfig:
    """Registration settings; lengths in mm.

    inlier_threshold = 10 mm: about 5% of a 100-300 mm tabletop object, and above the error of a match
    localised to one 192 x 192 feature cell (~2.5-3.5 px, 3-5 mm at 0.5-1 m) plus depth noise.
    """

    solver: str = setting("spectral", choices=SOLVERS)
    inlier_threshold: float = setting(10.0, gt=0.0)
    ransac_iterations: int = setting(5000, ge=1)
    seed: int = setting(0, ge=0)
    spectral_max_seeds: int = setting(100, ge=1)
    spectral_k1: int = setting(30, ge=1)
    spectral_k2: int = setting(20, ge=1)
    confidence_saturation: int = setting(50, ge=1)
    icp: bool = False
    icp_iterations: int = setting(30, ge=1)
    icp_max_distance: float = setting(20.0, gt=0.0)
    icp_trim_ratio: float = setting(0.8, gt=0.0, le=1.0)

    def __post_init__(self) -> None:
        validate_settings(self)


def register(
    P_a: np.ndarray,
    P_q: np.ndarray,
    cfg: RegistrationConfig | None = None,
    cloud_a: np.ndarray | None = None,
    cloud_q: np.ndarray | None = None,
) -> RegistrationResult:
    """Estimate T_aq from (M, 3) correspondences P_a -> P_q in mm.

    cloud_a, cloud_q: (N, 3) / (K, 3) masked object clouds of both views, needed when cfg.icp is on.
    Failures (too few or inconsistent correspondences) come back as results with T = None and a reason.
    """
    cfg = cfg or RegistrationConfig()
    if cfg.icp and (cloud_a is None or cloud_q is None):
        raise OryonInputError("ICP refinement needs the object point clouds of both views")
    if cfg.solver == "ransac":
        result = ransac_kabsch(P_a, P_q, cfg.inlier_threshold, cfg.ransac_iterations, cfg.seed,
                               saturation=cfg.confidence_saturation)
    else:
        result = spectral_registration(P_a, P_q, cfg.inlier_threshold, max_seeds=cfg.spectral_max_seeds,
                                       k1=cfg.spectral_k1, k2=cfg.spectral_k2,
                                       saturation=cfg.confidence_saturation)
    if not (cfg.icp and result.success):
        return result
    T = icp_refine(result.T, cloud_a, cloud_q, cfg.icp_iterations, cfg.icp_max_distance, cfg.icp_trim_ratio,
                   seed=cfg.seed)
    inliers = residuals(T, np.asarray(P_a, dtype=np.float64), np.asarray(P_q, dtype=np.float64)) < cfg.inlier_threshold
    return RegistrationResult(T, inliers, confidence(inliers, cfg.confidence_saturation), None)


__all__ = [
    "RegistrationConfig",
    "RegistrationResult",
    "register",
    "ransac_kabsch",
    "spectral_registration",
    "icp_refine",
]
