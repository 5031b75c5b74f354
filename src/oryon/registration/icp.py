"""Trimmed ICP (point-to-point or point-to-plane) to refine a pose on the masked object point clouds.

The two views see different parts of the object, so only the `trim_ratio` closest pairs within
`max_distance` drive each update (trimmed ICP); the rest is treated as non-overlap. Point-to-plane lets
the clouds slide along the surface, which two views sampling it at different places need.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from oryon.errors import OryonInputError
from oryon.geometry import kabsch, subsample, transform_points
from oryon.parallel import map_halves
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


def _point_to_plane_steps(src: np.ndarray, dst: np.ndarray, normals: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(S, 4, 4) small motions minimising sum(w ((R src + t - dst) . n)^2), linearised about the identity,
    for S sets of (S, N, 3) paired points and normals with (S, N) weights."""
    J = np.concatenate([np.cross(src, normals), normals], axis=2)
    r = np.sum((src - dst) * normals, axis=2)
    Jw = np.swapaxes(J * weights[..., None], 1, 2)  # (S, 6, N)
    x = np.linalg.solve(Jw @ J + 1e-9 * np.eye(6), -(Jw @ r[..., None]))[..., 0]
    steps = np.broadcast_to(np.eye(4), (len(x), 4, 4)).copy()
    steps[:, :3, :3] = Rotation.from_rotvec(x[:, :3]).as_matrix()
    steps[:, :3, 3] = x[:, 3:]
    return steps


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
    """Refine T (dst ~ T src) by trimmed ICP, point-to-point or point-to-plane.

    Args:
        T: (4, 4) initial transform, or (S, 4, 4) initial transforms refined independently (one k-d tree
            query and one batched fit per iteration serve all of them; a large batch runs in two threads).
        src_points: (N, 3) source cloud in mm (e.g. the anchor's masked object points).
        dst_points: (K, 3) target cloud in mm (the query's).
        max_distance: pairs further apart (mm) are ignored.
        trim_ratio: fraction of the remaining closest pairs used per update.
        max_points: the source is randomly subsampled to this many points, for speed.
        tol: a transform stops when an update moves the source by less than this (mm, RMS).
        point_to_plane: minimise distances to the target's tangent planes instead of to its points.
    Returns:
        refined transform(s), shaped as T; a transform stays as it is while too few pairs overlap.
    """
    Ts = np.array(T, dtype=np.float64).reshape(-1, 4, 4)
    src, dst = _check_cloud(src_points, "source"), _check_cloud(dst_points, "target")
    if len(src) < MIN_CORRESPONDENCES or len(dst) < MIN_CORRESPONDENCES:
        return Ts.reshape(np.shape(T))
    src = subsample(src, max_points, seed)
    normals = None
    if point_to_plane:
        dst = subsample(dst, 2 * max_points, seed + 1)  # normals cost kNN per point: a denser target adds little
        normals = surface_normals(dst)
    refined = map_halves(_refine_batch, Ts, src, dst, normals, cKDTree(dst), max_iterations, max_distance,
                         trim_ratio, tol)
    return refined.reshape(np.shape(T))


def _refine_batch(Ts: np.ndarray, src: np.ndarray, dst: np.ndarray, normals: np.ndarray | None, tree: cKDTree,
                  max_iterations: int, max_distance: float, trim_ratio: float, tol: float) -> np.ndarray:
    """The ICP iterations of `icp_refine` for (S, 4, 4) transforms, each independent of the others."""
    Ts = Ts.copy()
    active = np.arange(len(Ts))
    for _ in range(max_iterations):
        moved = transform_points(Ts[active], src)
        dist, nn = tree.query(moved.reshape(-1, 3), distance_upper_bound=max_distance)
        dist, nn = dist.reshape(len(active), -1), np.minimum(nn, len(dst) - 1).reshape(len(active), -1)
        # the trim_ratio closest of the pairs within max_distance (stable order: ties keep the earlier point)
        kept_count = np.ceil(trim_ratio * np.isfinite(dist).sum(1)).astype(np.int64)
        rank = np.empty_like(nn)
        np.put_along_axis(rank, np.argsort(dist, axis=1, kind="stable"), np.arange(dist.shape[1])[None], axis=1)
        keep = (rank < kept_count[:, None]) & np.isfinite(dist)
        fits = kept_count >= MIN_CORRESPONDENCES
        if not fits.any():
            break
        active, moved, nn, keep = active[fits], moved[fits], nn[fits], keep[fits].astype(np.float64)
        steps = (kabsch(moved, dst[nn], keep) if normals is None else
                 _point_to_plane_steps(moved, dst[nn], normals[nn], keep))
        Ts[active] = steps @ Ts[active]
        shift = np.sqrt(np.sum(keep * np.sum((transform_points(steps, moved) - moved) ** 2, axis=2), 1) / keep.sum(1))
        active = active[shift >= tol]
        if len(active) == 0:
            break
    return Ts
