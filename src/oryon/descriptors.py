"""Shape descriptors of the masked object and matching that uses them.

The paper matches visual features only. Many objects are plain-coloured, and appearance cannot tell one
side of a white mug from the other, but the depth of every masked pixel is known: we describe each point
of the object's cloud by FPFH (Rusu et al. 2009, via Open3D), which is invariant to rigid motions, and
match on it alone (`descriptor="geometric"`) or on it concatenated with the network's features at the
same points (`descriptor="fused"`).

Both views are voxel-downsampled with one voxel size, taken from the visible extent of the two masked
clouds (no CAD model is needed), so that point density and FPFH radii mean the same in both views.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oryon.errors import OryonInputError
from oryon.geometry import cached_per_mask, masked_points, project
from oryon.settings import setting, validate_settings


@dataclass
class GeometricConfig:
    """FPFH on the voxel-downsampled masked cloud; sizes are multiples of the voxel.

    voxel_fraction: voxel = fraction x the object's visible extent (robust bounding-box diagonal of the
        masked clouds; the larger of the two views).
    normal_radius, feature_radius: normal-estimation and FPFH radii, in voxels.
    outlier_neighbours, outlier_std: statistical outlier removal (flying pixels at depth edges, mask
        bleeding onto the background); 0 neighbours switches it off.
    visual_weight: share w of the visual part in "fused" descriptors (cos = (1 - w) cos_fpfh + w cos_visual).
    max_dist, mutual: point matches are kept where dist = 0.5 (1 - cos) <= max_dist (and, if mutual, where
        they are each other's nearest neighbour).
    both_directions: match A's points to their nearest neighbours in Q and Q's to theirs in A, and keep
        both sets: a point whose nearest neighbour is wrong one way is often right the other way
        (validation split: AR 72.9 -> 74.5 clean, 65.5 -> 68.4 noisy, with 1500 matches).
    max_matches: at most this many point matches, best first (more than the paper's 500 visual matches:
        on the validation split 1000 gave RANSAC more correct ones to sample than 500, and 1500 more
        than 1000 once matches go both directions).
    feature_radius 4 voxels (5 in Open3D's recipe) was chosen on the validation split (AR 69.9 -> 71.1
    clean, 62.9 both at 4 and 5 with noisy depth).
    """

    voxel_fraction: float = setting(1 / 30, gt=0.0, lt=1.0)
    normal_radius: float = setting(2.0, gt=0.0)
    feature_radius: float = setting(4.0, gt=0.0)
    outlier_neighbours: int = setting(16, ge=0)
    outlier_std: float = setting(2.0, gt=0.0)
    visual_weight: float = setting(0.5, ge=0.0, le=1.0)
    max_dist: float = setting(1.0, ge=0.0, le=1.0)
    max_matches: int = setting(1500, ge=1)
    mutual: bool = False
    both_directions: bool = True

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass
class ObjectCloud:
    """The masked object of one view, downsampled: points (N, 3) mm in the camera frame, unit normals
    (N, 3) facing the camera, FPFH descriptors (N, 33), the pixels (N, 2) (u, v) the points project to and
    the voxel size (mm) used."""

    points: np.ndarray
    normals: np.ndarray
    fpfh: np.ndarray
    uv: np.ndarray
    voxel: float

    @classmethod
    def empty(cls, voxel: float = 0.0) -> "ObjectCloud":
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 33)), np.zeros((0, 2)), voxel)

    def __len__(self) -> int:
        return len(self.points)


def visible_extent(points: np.ndarray) -> float:
    """Diagonal (mm) of the 2nd-98th percentile box of (N, 3) points: the object's visible size, robust to
    the few background pixels a mask lets through."""
    if len(points) < 2:
        return 0.0
    lo, hi = np.percentile(points, [2, 98], axis=0)
    return float(np.linalg.norm(hi - lo))


def voxel_size(cloud_a: np.ndarray, cloud_q: np.ndarray, cfg: GeometricConfig) -> float:
    """One voxel size (mm) for both views, from the larger visible extent of the two masked clouds."""
    return max(visible_extent(cloud_a), visible_extent(cloud_q)) * cfg.voxel_fraction


def open3d_module():
    try:
        import open3d as o3d
    except ImportError:  # an optional dependency: the visual matcher works without it
        raise OryonInputError("geometric descriptors need Open3D: pip install open3d-cpu") from None
    return o3d


def object_cloud(points: np.ndarray, K: np.ndarray, voxel: float, cfg: GeometricConfig) -> ObjectCloud:
    """Downsample (N, 3) camera points (mm) on a `voxel` grid, estimate normals facing the camera and FPFH.

    K: (3, 3) intrinsics of the view, to give each downsampled point its pixel.
    """
    o3d = open3d_module()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd = pcd.voxel_down_sample(voxel)
    if cfg.outlier_neighbours > 0 and len(pcd.points) > cfg.outlier_neighbours:
        pcd, _ = pcd.remove_statistical_outlier(cfg.outlier_neighbours, cfg.outlier_std)
    if len(pcd.points) < 3:
        return ObjectCloud.empty(voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius * voxel, max_nn=30))
    # FPFH depends on the normals' sign: orient them towards the camera, which sees the outer surface in
    # both views, so the same surface point gets the same sign in A and Q.
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.feature_radius * voxel, max_nn=100))
    pts = np.asarray(pcd.points)
    return ObjectCloud(pts, np.asarray(pcd.normals), np.asarray(fpfh.data).T.copy(), project(pts, K), voxel)


def object_clouds(depth_a: np.ndarray, K_a: np.ndarray, mask_a: np.ndarray, depth_q: np.ndarray,
                  K_q: np.ndarray, mask_q: np.ndarray, cfg: GeometricConfig,
                  cache: dict | None = None) -> tuple[ObjectCloud, ObjectCloud]:
    """The masked, downsampled object clouds of both views, on one voxel size (see `voxel_size`).

    depth_*: (H, W) mm, 0 = missing; K_*: (3, 3); mask_*: (H, W) bool object masks.
    cache: a `oryon.geometry.cached_per_mask` cache of calls on the same two views and settings: each
        view's masked points are then made once per mask, its cloud once per mask and voxel size.
    """
    full_a, full_q = masked_points(depth_a, K_a, mask_a, 0, cache), masked_points(depth_q, K_q, mask_q, 1, cache)
    voxel = voxel_size(full_a, full_q, cfg)
    if voxel <= 0:
        return ObjectCloud.empty(), ObjectCloud.empty()
    return tuple(cached_per_mask(cache, ("object cloud", side, voxel), mask, lambda: object_cloud(points, K, voxel, cfg))
                 for side, (points, K, mask) in enumerate(((full_a, K_a, mask_a), (full_q, K_q, mask_q))))


def sample_grid(features: np.ndarray, uv: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """Features (D, h, w) of a grid spanning an (H, W) image, read at (N, 2) pixels (u, v) by the
    nearest cell (the inverse of the cell-centre mapping used for visual matches) -> (N, D)."""
    D, h, w = features.shape
    H, W = image_hw
    x = np.clip(np.floor((uv[:, 0] + 0.5) * w / W), 0, w - 1).astype(np.int64)
    y = np.clip(np.floor((uv[:, 1] + 0.5) * h / H), 0, h - 1).astype(np.int64)
    return features[:, y, x].T


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Rows of (N, D) scaled to unit length (zero rows stay zero)."""
    x = np.asarray(x, np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def point_descriptors(cloud: ObjectCloud, kind: str, visual_weight: float = 0.5,
                      visual_features: np.ndarray | None = None, image_hw: tuple[int, int] | None = None) -> np.ndarray:
    """(N, D) unit descriptors of the cloud's points.

    kind: "geometric" (FPFH) or "fused": sqrt(1 - w) FPFH (+) sqrt(w) visual, each part unit length, so
        the cosine of two fused descriptors is (1 - w) cos_fpfh + w cos_visual with w = visual_weight.
    visual_features: (D, h, w) network features of the view (for "fused"), image_hw its (H, W).
    """
    geo = l2_normalise(cloud.fpfh)
    if kind == "geometric":
        return geo
    if kind != "fused":
        raise OryonInputError(f"unknown point descriptor {kind!r}")
    if visual_features is None or image_hw is None:
        raise OryonInputError("fused descriptors need the view's visual features")
    vis = l2_normalise(sample_grid(np.asarray(visual_features), cloud.uv, image_hw))
    return np.concatenate([np.sqrt(1 - visual_weight) * geo, np.sqrt(visual_weight) * vis], axis=1)
