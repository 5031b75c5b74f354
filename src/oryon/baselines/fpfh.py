"""The training-free 3D baseline: FPFH + RANSAC + point-to-plane ICP on the masked object clouds.

What a geometry person would try first (Open3D's global registration recipe): both masked clouds are
voxel-downsampled with one voxel size taken from their visible extent (`oryon.descriptors`), described
by FPFH, matched by RANSAC over feature correspondences, then refined by point-to-plane ICP. It uses no
network and no image, only depth inside the masks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oryon.descriptors import GeometricConfig, ObjectCloud, open3d_module, object_clouds
from oryon.matching import Matches
from oryon.registration.result import RegistrationResult
from oryon.settings import setting, validate_settings

MIN_POINTS = 10


@dataclass
class FpfhBaselineConfig:
    """Distances are multiples of the voxel (Open3D's tutorial values, FPFH radius 5 voxels included:
    the baseline keeps them, the default matcher's radius was tuned on the validation split).

    ransac_distance: inlier distance of RANSAC; icp_distance: correspondence distance of the ICP.
    ransac_iterations, ransac_confidence: RANSAC's stopping criteria; seed: Open3D's random seed.
    """

    geometric: GeometricConfig = field(default_factory=lambda: GeometricConfig(feature_radius=5.0))
    mutual_filter: bool = True
    ransac_distance: float = setting(1.5, gt=0.0)
    icp_distance: float = setting(0.8, gt=0.0)
    ransac_iterations: int = setting(100000, ge=1)
    ransac_confidence: float = setting(0.999, gt=0.0, lt=1.0)
    seed: int = setting(0, ge=0)

    def __post_init__(self) -> None:
        validate_settings(self)


def _pcd(cloud: ObjectCloud):
    o3d = open3d_module()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
    pcd.normals = o3d.utility.Vector3dVector(cloud.normals)
    return pcd


def fpfh_registration(depth_a: np.ndarray, K_a: np.ndarray, mask_a: np.ndarray, depth_q: np.ndarray,
                      K_q: np.ndarray, mask_q: np.ndarray,
                      cfg: FpfhBaselineConfig | None = None) -> tuple[Matches, RegistrationResult]:
    """T_aq from the masked depth of both views.

    depth_*: (H, W) mm, 0 = missing; K_*: (3, 3); mask_*: (H, W) bool.
    Returns the RANSAC inlier correspondences (as matches with their 3D points) and the registration
    (confidence = RANSAC fitness: the share of anchor points with a query point within the inlier distance).
    """
    cfg = cfg or FpfhBaselineConfig()
    o3d = open3d_module()
    reg = o3d.pipelines.registration
    cloud_a, cloud_q = object_clouds(depth_a, K_a, mask_a, depth_q, K_q, mask_q, cfg.geometric)
    if min(len(cloud_a), len(cloud_q)) < MIN_POINTS:
        return Matches.empty(), RegistrationResult.failure(
            f"too few object points with depth ({len(cloud_a)} / {len(cloud_q)} < {MIN_POINTS})", 0)
    voxel = cloud_a.voxel
    pcd_a, pcd_q = _pcd(cloud_a), _pcd(cloud_q)
    feat_a, feat_q = reg.Feature(), reg.Feature()
    feat_a.data, feat_q.data = cloud_a.fpfh.T.copy(), cloud_q.fpfh.T.copy()
    o3d.utility.random.seed(cfg.seed)
    ransac = reg.registration_ransac_based_on_feature_matching(
        pcd_a, pcd_q, feat_a, feat_q, cfg.mutual_filter, cfg.ransac_distance * voxel,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(cfg.ransac_distance * voxel)],
        reg.RANSACConvergenceCriteria(cfg.ransac_iterations, cfg.ransac_confidence))
    corr = np.asarray(ransac.correspondence_set, dtype=np.int64).reshape(-1, 2)
    matches = Matches(cloud_a.uv[corr[:, 0]], cloud_q.uv[corr[:, 1]], np.ones(len(corr)),
                      cloud_a.points[corr[:, 0]], cloud_q.points[corr[:, 1]])
    if len(corr) < 3:
        return matches, RegistrationResult.failure("RANSAC found no consistent FPFH correspondences", len(corr))
    icp = reg.registration_icp(pcd_a, pcd_q, cfg.icp_distance * voxel, ransac.transformation,
                               reg.TransformationEstimationPointToPlane())
    T = np.asarray(icp.transformation, dtype=np.float64)
    moved = matches.P_a @ T[:3, :3].T + T[:3, 3]
    inliers = np.linalg.norm(moved - matches.P_q, axis=1) < cfg.ransac_distance * voxel
    return matches, RegistrationResult(T, inliers, float(ransac.fitness), None)
