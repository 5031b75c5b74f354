"""BOP'19 recalls (VSD, MSSD, MSPD, AR) and ADD(S)-0.1d for one pose, and their dataset summary.

A pose is correct at a threshold when its error is strictly below it (as in BOP's pose matching).
Thresholds are built with np.arange exactly as the BOP toolkit does, so ties resolve the same.
Per-pair recalls averaged over pairs equal BOP's recall (true positives / targets) since every
pair is one target; a failed estimate (no pose) is wrong at every threshold.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oryon.errors import OryonInputError, OryonInternalError
from oryon.metrics.masks import mean_iou
from oryon.metrics.pose import add_or_adds, has_symmetry, mspd, mssd, query_pose_from_relative, symmetry_transforms
from oryon.metrics.vsd import VSD_TAUS, vsd

VSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)   # correctness thresholds on the VSD error
MSSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)  # fractions of the diameter
MSPD_THRESHOLDS = np.arange(5, 51, 5).astype(np.float64)  # px at 640 px image width
MSPD_REFERENCE_WIDTH = 640.0
ADD_THRESHOLD = 0.1                            # fraction of the diameter
METRIC_KEYS = ("AR", "VSD", "MSSD", "MSPD", "ADD")


@dataclass
class MetricsConfig:
    """BOP'19 evaluation settings (defaults as the BOP toolkit and the paper)."""

    vsd_delta: float = 15.0          # mm, visibility tolerance
    vsd_taus: tuple[float, ...] = tuple(VSD_TAUS)
    vsd_thresholds: tuple[float, ...] = tuple(VSD_THRESHOLDS)
    mssd_thresholds: tuple[float, ...] = tuple(MSSD_THRESHOLDS)
    mspd_thresholds: tuple[float, ...] = tuple(MSPD_THRESHOLDS)
    add_threshold: float = ADD_THRESHOLD
    visib_mode: str = "bop19"


@dataclass
class EvalObject:
    """What the metrics need of one object model.

    points: (N, 3) model vertices, mm. syms: (S, 4, 4) symmetry transforms (identity first).
    symmetric: use ADD-S for ADD(S). mesh: the model for rendering (VSD).
    """

    points: np.ndarray
    diameter: float
    syms: np.ndarray = field(default_factory=lambda: np.eye(4)[None])
    symmetric: bool = False
    mesh: object = None

    @classmethod
    def from_model_info(cls, points: np.ndarray, model_info: dict, mesh=None,
                        max_sym_disc_step: float = 0.01) -> "EvalObject":
        """Build from BOP models_info (diameter, symmetries_discrete / _continuous)."""
        if "diameter" not in model_info or not model_info["diameter"] > 0:
            raise OryonInputError("models_info entry needs a positive 'diameter'")
        return cls(points=np.asarray(points, dtype=np.float64), diameter=float(model_info["diameter"]),
                   syms=symmetry_transforms(model_info, max_sym_disc_step),
                   symmetric=has_symmetry(model_info), mesh=mesh)


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray, obj: EvalObject, K: np.ndarray, depth_test: np.ndarray,
                cfg: MetricsConfig | None = None) -> dict:
    """Raw errors of one estimate: e_vsd (per tau), e_mssd (mm), e_mspd (px), e_add (mm, ADD or ADD-S).

    As BOP's error script, MSSD and ADD(S) are inf when the two model centres are a diameter or
    more apart (wrong at any threshold anyway), and VSD is 1 when the bounding spheres' projections
    do not overlap.
    """
    cfg = cfg or MetricsConfig()
    if obj.mesh is None:
        raise OryonInputError("VSD needs the object's mesh (EvalObject.mesh)")
    T_est, T_gt = np.asarray(T_est, dtype=np.float64), np.asarray(T_gt, dtype=np.float64)
    far = np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]) >= obj.diameter
    e_vsd = vsd(T_est, T_gt, obj.mesh, depth_test, K, obj.diameter, delta=cfg.vsd_delta, taus=cfg.vsd_taus,
                visib_gt_mode=cfg.visib_mode)
    return {
        "e_vsd": [float(e) for e in e_vsd],
        "e_mssd": float("inf") if far else mssd(T_est, T_gt, obj.points, obj.syms),
        "e_mspd": mspd(T_est, T_gt, K, obj.points, obj.syms),
        "e_add": float("inf") if far else add_or_adds(T_est, T_gt, obj.points, obj.symmetric),
    }


def _recall(errors, thresholds) -> float:
    errors = np.atleast_1d(np.asarray(errors, dtype=np.float64))
    return float((errors[:, None] < np.asarray(thresholds, dtype=np.float64)[None, :]).mean())


def recalls_from_errors(errors: dict, diameter: float, image_width: int, cfg: MetricsConfig | None = None) -> dict:
    """Recalls in 0..1 of one estimate from its `pose_errors`.

    VSD: mean over every (tau, threshold) of [e_vsd(tau) < threshold] (10 x 10 by default).
    MSSD: mean over thresholds of [e_mssd / diameter < threshold].
    MSPD: mean over thresholds of [e_mspd * 640 / image_width < threshold].
    ADD: [e_add / diameter < 0.1]. AR = mean(VSD, MSSD, MSPD).
    """
    cfg = cfg or MetricsConfig()
    if len(errors["e_vsd"]) != len(cfg.vsd_taus):
        raise OryonInternalError(f"expected {len(cfg.vsd_taus)} VSD errors, got {len(errors['e_vsd'])}")
    out = {
        "VSD": _recall(errors["e_vsd"], cfg.vsd_thresholds),
        "MSSD": _recall(errors["e_mssd"] / diameter, cfg.mssd_thresholds),
        "MSPD": _recall((MSPD_REFERENCE_WIDTH / image_width) * np.asarray(errors["e_mspd"]),
                        cfg.mspd_thresholds),
        "ADD": _recall(errors["e_add"] / diameter, [cfg.add_threshold]),
    }
    out["AR"] = (out["VSD"] + out["MSSD"] + out["MSPD"]) / 3.0
    return out


def score_pose(T_est: np.ndarray | None, T_gt: np.ndarray, obj: EvalObject, K: np.ndarray, depth_test: np.ndarray,
               cfg: MetricsConfig | None = None) -> dict:
    """Score one estimate on the test (query) image.

    Args:
        T_est: (4, 4) estimated model-to-camera pose (mm), or None for a failed estimate.
        T_gt: (4, 4) GT model-to-camera pose.
        obj: the object (`EvalObject`).
        K: (3, 3) intrinsics; depth_test: (H, W) test depth in mm (its width scales MSPD).
    Returns:
        {'AR', 'VSD', 'MSSD', 'MSPD', 'ADD'} recalls in 0..1 (all 0 when failed), 'failed',
        and the raw errors 'e_vsd', 'e_mssd', 'e_mspd', 'e_add' (None when failed).
    """
    cfg = cfg or MetricsConfig()
    if T_est is None:
        return {**{k: 0.0 for k in METRIC_KEYS}, "failed": True,
                "e_vsd": None, "e_mssd": None, "e_mspd": None, "e_add": None}
    errors = pose_errors(T_est, T_gt, obj, K, depth_test, cfg)
    return {**recalls_from_errors(errors, obj.diameter, np.shape(depth_test)[1], cfg), "failed": False, **errors}


def score_relative_pose(T_aq_est: np.ndarray | None, T_m2c_anchor: np.ndarray, T_m2c_query: np.ndarray,
                        obj: EvalObject, K_query: np.ndarray, depth_query: np.ndarray,
                        cfg: MetricsConfig | None = None) -> dict:
    """Score an estimated relative pose T_aq the way Oryon is evaluated: on the query image.

    The estimate becomes the model-to-query pose T_aq_est @ T_m2c_anchor (the anchor's GT pose
    carried over) and is compared with T_m2c_query; None = failed, as in `score_pose`.
    """
    T_est = None if T_aq_est is None else query_pose_from_relative(T_aq_est, T_m2c_anchor)
    return score_pose(T_est, T_m2c_query, obj, K_query, depth_query, cfg)


def summarize(pairs: list[dict]) -> dict:
    """Dataset scores as the paper prints them.

    Returns {'AR', 'VSD', 'MSSD', 'MSPD', 'ADD', 'mIoU'} in 0..100 (means over all pairs, a failed
    pair counting 0 on every pose metric; mIoU over the anchor and query masks of every pair that
    carries 'iou_anchor' / 'iou_query', NaN if none), 'n_pairs' and 'n_failed'.
    """
    if not pairs:
        raise OryonInputError("no pairs to summarize")
    out = {}
    for key in METRIC_KEYS:
        out[key] = 100.0 * float(np.mean([0.0 if p.get("failed") else float(p[key]) for p in pairs]))
    out["mIoU"] = 100.0 * mean_iou(pairs)
    out["n_pairs"] = len(pairs)
    out["n_failed"] = sum(bool(p.get("failed")) for p in pairs)
    return out
