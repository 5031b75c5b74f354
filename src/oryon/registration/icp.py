"""Trimmed ICP (point-to-point or point-to-plane) to refine a pose on the masked object point clouds.

The two views see different parts of the object, so only the `trim_ratio` closest pairs within
`max_distance` drive each update (trimmed ICP); the rest is treated as non-overlap. Point-to-plane lets
the clouds slide along the surface, which two views sampling it at different places need.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from oryon.errors import OryonInputError
from oryon.geometry import axis_angle_to_R, kabsch, make_T, subsample, transform_points
from oryon.registration.result import MIN_CORRESPONDENCES


def _check_cloud(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise OryonInputError(f"{name} cloud must be (N, 3), got shape {points.shape}")
    return points[np.all(np.isfinite(points), axis=1)]


def surface_normals(points: np.ndarray, neighbours: int = 12) -> np.ndarray:
    """(N, 3) unit normals of (N, 3) points from the PCA of each point's nearest neighbours (sign arbitrary:
    point-to-plane residuals do not depend on it)."""
    k = min(neighbours, len(points))
    _, nn = cKDTree(points).query(points, k=k)
    local = points[nn] - points[nn].mean(1, keepdims=True)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))[1][:, :, 0]


def _point_to_plane_step(src: np.ndarray, dst: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(4, 4) small motion minimising sum(((R src + t - dst) . n)^2), linearised about the identity."""
    J = np.concatenate([np.cross(src, normals), normals], axis=1)
    r = np.einsum("ni,ni->n", src - dst, normals)
    x = np.linalg.lstsq(J.T @ J + 1e-9 * np.eye(6), -J.T @ r, rcond=None)[0]
    angle = np.linalg.norm(x[:3])
    R = np.eye(3) if angle < 1e-12 else axis_angle_to_R(x[:3] / angle, angle)
    return make_T(R, x[3:])


def icp_refine(
    T: np.ndarray,
    src_points: np.ndarray,
    dst_points: np.ndarray,
    max_iterations: int = 30,
    max_distance: float = 20.0,
    trim_ratio: float = 0.8,
    max_points: int = 5000,
    tol: float = 1e-4,
    seed: int = 0,
    point_to_plane: bool = False,
) -> np.ndarray:
    """Refine T (dst ~ T src) by trimmed point-to-point ICP.

    Args:
        T: (4, 4) initial transform.
        src_points: (N, 3) source cloud in mm (e.g. the anchor's masked object points).
        dst_points: (K, 3) target cloud in mm (the query's).
        max_distance: pairs further apart (mm) are ignored.
        trim_ratio: fraction of the remaining closest pairs used per update.
        max_points: the source is randomly subsampled to this many points, for speed.
        tol: stop when an update moves the source by less than this (mm, RMS).
        point_to_plane: minimise distances to the target's tangent planes instead of to its points.
    Returns:
        (4, 4) refined transform; T itself when too few pairs overlap.
    """
    src, dst = _check_cloud(src_points, "source"), _check_cloud(dst_points, "target")
    if len(src) < MIN_CORRESPONDENCES or len(dst) < MIN_CORRESPONDENCES:
        return T
    src = subsample(src, max_points, seed)
    normals = None
    if point_to_plane:
        dst = subsample(dst, 2 * max_points, seed + 1)  # normals cost kNN per point: a denser target adds little
        normals = surface_normals(dst)
    tree = cKDTree(dst)
    T_cur = np.asarray(T, dtype=np.float64)
    for _ in range(max_iterations):
        moved = transform_points(T_cur, src)
        dist, nn = tree.query(moved, distance_upper_bound=max_distance)
        close = np.nonzero(np.isfinite(dist))[0]
        keep = close[np.argsort(dist[close])[: int(np.ceil(trim_ratio * len(close)))]]
        if len(keep) < MIN_CORRESPONDENCES:
            break
        step = (kabsch(moved[keep], dst[nn[keep]]) if normals is None else
                _point_to_plane_step(moved[keep], dst[nn[keep]], normals[nn[keep]]))
        T_cur = step @ T_cur
        shift = np.sqrt(np.mean(np.sum((transform_points(step, moved[keep]) - moved[keep]) ** 2, axis=1)))
        if shift < tol:
            break
    return T_cur
