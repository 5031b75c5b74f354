"""Pose and mask metrics: BOP'19 VSD / MSSD / MSPD / AR, ADD(S)-0.1d, mask IoU."""
from oryon.metrics.masks import (
    MASK_OUTCOMES,
    mask_iou,
    mask_outcome,
    mask_outcome_table,
    mean_iou,
    pair_ious,
    pair_mask_outcomes,
    summarize_mask_outcomes,
)
from oryon.metrics.pose import (
    add,
    add_or_adds,
    adds,
    camera_distance,
    has_symmetry,
    mspd,
    mssd,
    query_pose_from_relative,
    symmetry_transforms,
)
from oryon.metrics.recall import (
    ADD_THRESHOLD,
    MSPD_THRESHOLDS,
    MSSD_THRESHOLDS,
    VSD_THRESHOLDS,
    EvalObject,
    MetricsConfig,
    pose_errors,
    recalls_from_errors,
    score_pose,
    score_relative_pose,
    summarize,
)
from oryon.metrics.vsd import VSD_TAUS, depth_to_distance, visibility_mask, vsd, vsd_errors

__all__ = [
    "ADD_THRESHOLD", "MASK_OUTCOMES", "MSPD_THRESHOLDS", "MSSD_THRESHOLDS", "VSD_TAUS", "VSD_THRESHOLDS",
    "EvalObject", "MetricsConfig",
    "add", "add_or_adds", "adds", "camera_distance", "depth_to_distance", "has_symmetry", "mask_iou",
    "mask_outcome", "mask_outcome_table", "mean_iou", "mspd", "mssd", "pair_ious", "pair_mask_outcomes", "pose_errors", "query_pose_from_relative", "recalls_from_errors",
    "score_pose", "score_relative_pose", "summarize", "summarize_mask_outcomes", "symmetry_transforms", "visibility_mask", "vsd", "vsd_errors",
]
