"""Robust registration of 3D correspondences: T_aq with P_q ~ T_aq P_a (mm).

`register` dispatches to RANSAC + Kabsch with an edge-length checker (default, chosen on the validation
split for shape matches), to the spectral solver (PointDSC's training-free spatial-consistency core with
SC2-PCR's second-order consistency) or to PointDSC itself (the paper's solver; it needs the released
3DMatch weights, `registration.pointdsc_weights`), then refines with ICP (point-to-plane by default).

With `verify`, the solver proposes several hypotheses and the one most consistent with the observed
depth of both views wins (`oryon.registration.verify`); the confidence is then that consistency score.
Otherwise confidence = sqrt(inlier ratio * min(1, #inliers / confidence_saturation)): a pose backed by few
inliers, or by a small share of the matches, is not trusted.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from oryon.errors import OryonInputError
from oryon.settings import setting, validate_settings
from oryon.registration.icp import icp_refine
from oryon.registration.ransac import ransac_kabsch
from oryon.registration.result import RegistrationResult, confidence, residuals
from oryon.registration.spectral import spectral_registration
from oryon.registration.verify import DepthEvidence, best_verified, consistency_scores, flipped_hypotheses

SOLVERS = ("spectral", "ransac", "pointdsc")


@dataclass
class RegistrationConfig:
    """Registration settings; lengths in mm.

    inlier_threshold = 10 mm: about 5% of a 100-300 mm tabletop object, and above the error of a match
    localised to one 192 x 192 feature cell (~2.5-3.5 px, 3-5 mm at 0.5-1 m) plus depth noise.
    spacing_factor: for matches between sampled 3D points (spacing s mm, `Matches.spacing`), the inlier
        threshold and verification tolerance are at least spacing_factor x s and the ICP distance twice that.
    verify: choose among the solver's `verify_hypotheses` best hypotheses by depth consistency
        (`oryon.registration.verify`): points within `verify_tolerance` mm of the observed surface count
        for a pose, points in free space against it, with weight `free_space_weight`; a point on the
        surface counts by its colour agreement too, with weight `verify_colour_weight` (standardised
        colours `verify_colour_sigma` apart agree by exp(-1/2)). The 180-degree flips of the
        `verify_flips` best hypotheses join the candidates; with `icp`, the `verify_refine` most
        consistent candidates are refined by a short ICP (`verify_icp_iterations` on `verify_icp_points`
        points per view) and scored again. Colour weight and sigma, flips, refined count and RANSAC
        iterations were chosen on the validation split (README, `scripts/tune_shape_verify.sh`).
    screen_ransac_iterations, screen_hypotheses: a quick registration for screening many candidate mask
        pairs (`screening`): at most this many RANSAC samples and verified hypotheses, no ICP; with
        `verify` its confidence is the same depth-consistency score, of unrefined poses.
    pointdsc_weights: the released PointDSC (model_best.pkl with its config.json, or the unzipped
        `pretrained_models` folder); pointdsc_random_weights runs seeded random weights instead (checks
        only). PointDSC's own thresholds come from its config.json (metres); inlier_threshold only counts
        inliers.
    """

    solver: str = setting("ransac", choices=SOLVERS)
    inlier_threshold: float = setting(10.0, gt=0.0)
    ransac_iterations: int = setting(100000, ge=1)
    ransac_edge_ratio: float = setting(0.9, ge=0.0, le=1.0)
    seed: int = setting(0, ge=0)
    spectral_max_seeds: int = setting(100, ge=1)
    spectral_k1: int = setting(30, ge=1)
    spectral_k2: int = setting(20, ge=1)
    confidence_saturation: int = setting(50, ge=1)
    icp: bool = True
    icp_iterations: int = setting(30, ge=1)
    icp_max_distance: float = setting(20.0, gt=0.0)
    icp_trim_ratio: float = setting(0.8, gt=0.0, le=1.0)
    icp_point_to_plane: bool = True
    icp_points: int = setting(2000, ge=3)
    spacing_factor: float = setting(1.5, ge=0.0)
    verify: bool = True
    verify_hypotheses: int = setting(50, ge=1)
    verify_tolerance: float = setting(10.0, gt=0.0)
    free_space_weight: float = setting(1.0, ge=0.0)
    verify_colour_weight: float = setting(0.75, ge=0.0, le=1.0)
    verify_colour_sigma: float = setting(0.5, gt=0.0)
    verify_flips: int = setting(10, ge=0)
    verify_refine: int = setting(32, ge=0)
    verify_icp_iterations: int = setting(10, ge=1)
    verify_icp_points: int = setting(500, ge=3)
    screen_ransac_iterations: int = setting(5000, ge=1)
    screen_hypotheses: int = setting(20, ge=1)
    pointdsc_weights: str | None = None
    pointdsc_random_weights: bool = False

    def __post_init__(self) -> None:
        validate_settings(self)


def screening(cfg: RegistrationConfig) -> RegistrationConfig:
    """`cfg` made quick, to rank candidates by confidence rather than to report a pose (see screen_*)."""
    return dataclasses.replace(cfg, ransac_iterations=min(cfg.ransac_iterations, cfg.screen_ransac_iterations),
                               verify_hypotheses=min(cfg.verify_hypotheses, cfg.screen_hypotheses), icp=False)


def for_spacing(cfg: RegistrationConfig, spacing: float | None) -> RegistrationConfig:
    """`cfg` with tolerances no tighter than the sampling step of the matched points (see spacing_factor)."""
    if spacing is None:
        return cfg
    tol = cfg.spacing_factor * spacing
    return dataclasses.replace(cfg, inlier_threshold=max(cfg.inlier_threshold, tol),
                               verify_tolerance=max(cfg.verify_tolerance, tol),
                               icp_max_distance=max(cfg.icp_max_distance, 2 * tol))


def register(
    P_a: np.ndarray,
    P_q: np.ndarray,
    cfg: RegistrationConfig | None = None,
    cloud_a: np.ndarray | None = None,
    cloud_q: np.ndarray | None = None,
    evidence: tuple[DepthEvidence, DepthEvidence] | None = None,
) -> RegistrationResult:
    """Estimate T_aq from (M, 3) correspondences P_a -> P_q in mm.

    cloud_a, cloud_q: (N, 3) / (K, 3) masked object clouds of both views, needed when cfg.icp is on.
    evidence: the anchor's and the query's depth evidence, needed when cfg.verify is on.
    Failures (too few or inconsistent correspondences) come back as results with T = None and a reason.
    """
    cfg = cfg or RegistrationConfig()
    if cfg.icp and (cloud_a is None or cloud_q is None):
        raise OryonInputError("ICP refinement needs the object point clouds of both views")
    if cfg.verify and evidence is None:
        raise OryonInputError("pose verification needs the depth evidence of both views")
    count = cfg.verify_hypotheses if cfg.verify else 1
    if cfg.solver == "ransac":
        result = ransac_kabsch(P_a, P_q, cfg.inlier_threshold, cfg.ransac_iterations, cfg.seed,
                               saturation=cfg.confidence_saturation, num_hypotheses=count,
                               edge_ratio=cfg.ransac_edge_ratio)
    elif cfg.solver == "pointdsc":  # one hypothesis (its final_trans), also under verify
        from oryon.registration.pointdsc import get_pointdsc, pointdsc_registration  # torch only when asked

        net = get_pointdsc(cfg.pointdsc_weights, cfg.pointdsc_random_weights, cfg.seed)
        result = pointdsc_registration(P_a, P_q, net, cfg.inlier_threshold, cfg.confidence_saturation)
    else:
        result = spectral_registration(P_a, P_q, cfg.inlier_threshold, max_seeds=cfg.spectral_max_seeds,
                                       k1=cfg.spectral_k1, k2=cfg.spectral_k2,
                                       saturation=cfg.confidence_saturation, num_hypotheses=count)
    if not result.success or not (cfg.icp or cfg.verify):
        return result
    T, score = result.T, None
    weights = (cfg.verify_tolerance, cfg.free_space_weight, cfg.verify_colour_weight, cfg.verify_colour_sigma)
    if cfg.verify:
        anchor, query = evidence
        hypotheses = result.hypotheses if result.hypotheses is not None else result.T[None]
        hypotheses = np.concatenate([hypotheses, flipped_hypotheses(hypotheses[: cfg.verify_flips], anchor.points)])
        best, scores = best_verified(hypotheses, anchor, query, *weights)
        if cfg.icp:  # a rough but right pose can trail a precise wrong one until both are refined
            src, dst = anchor.points[: cfg.verify_icp_points], query.points[: cfg.verify_icp_points]
            top = np.argsort(-scores, kind="stable")[: cfg.verify_refine]
            refined = icp_refine(hypotheses[top], src, dst, cfg.verify_icp_iterations, cfg.icp_max_distance,
                                 cfg.icp_trim_ratio, seed=cfg.seed)
            _, refined_scores = best_verified(refined, anchor, query, *weights)
            hypotheses, scores = np.concatenate([hypotheses, refined]), np.concatenate([scores, refined_scores])
            best = int(np.argmax(scores))
        T, score = hypotheses[best], scores[best]
    if cfg.icp:
        T_icp = icp_refine(T, cloud_a, cloud_q, cfg.icp_iterations, cfg.icp_max_distance, cfg.icp_trim_ratio,
                           max_points=cfg.icp_points, seed=cfg.seed, point_to_plane=cfg.icp_point_to_plane)
        # ICP can slide two partial views into a wrong overlap: keep it only if the depth agrees more
        score_icp = None if score is None else consistency_scores(T_icp[None], *evidence, *weights)[0]
        if score is None or score_icp >= score:
            T, score = T_icp, score_icp
    inliers = residuals(T, np.asarray(P_a, dtype=np.float64), np.asarray(P_q, dtype=np.float64)) < cfg.inlier_threshold
    conf = confidence(inliers, cfg.confidence_saturation) if score is None else float(np.clip(score, 0.0, 1.0))
    return RegistrationResult(T, inliers, conf, None)


__all__ = [
    "DepthEvidence",
    "RegistrationConfig",
    "RegistrationResult",
    "register",
    "screening",
    "ransac_kabsch",
    "spectral_registration",
    "icp_refine",
]
