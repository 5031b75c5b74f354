"""Pose verification against the observed depth of both views.

A hypothesis T_aq is good when the anchor's object points, moved into the query camera, lie on the
query's observed surface inside the query mask, and none of them lies in front of an observed surface
(free space: the camera saw through that spot, so the object cannot be there). The same holds the other
way round with the inverse pose; the score averages both directions, so neither view's occlusions
decide alone. Points that land behind the observed surface (hidden) or outside the image say nothing.

Shape alone cannot tell a box from the box turned over, or a cap from its mirror pose. Where the views
carry colour, a point on the observed surface can also count by how well its colour agrees with the
colour seen there (`colour_weight`): each view's colours are standardised over its object mask first,
so a change of light between the two scenes (gain and offset per channel) does not count against a pose.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from oryon.geometry import invert_T, project, transform_points
from oryon.parallel import map_threads


COLOUR_STD_FLOOR = 8.0  # of 255: a plain-coloured object's pixel noise must not become a colour pattern


class StandardisedColours:
    """A view's colours minus the object's mean, over its standard deviation per channel ((H, W, 3) uint8
    image, (H, W) bool mask), read at the pixels asked for: colours[rows, cols] -> (N, 3) float32.
    Only the pixels read are standardised: verification reads a few thousand, not the whole image."""

    def __init__(self, rgb: np.ndarray, mask: np.ndarray):
        self.rgb = np.asarray(rgb)
        inside = self.rgb[np.asarray(mask, bool)].astype(np.float32)
        self.empty = len(inside) == 0
        if not self.empty:
            self.mean, self.scale = inside.mean(0), np.maximum(inside.std(0), COLOUR_STD_FLOOR)

    def __getitem__(self, pixels: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        values = self.rgb[pixels].astype(np.float32)
        return np.zeros_like(values) if self.empty else (values - self.mean) / self.scale


@dataclass
class DepthEvidence:
    """What one view offers to check a pose: object points (N, 3) mm (downsampled masked cloud), the depth
    (H, W) mm with 0 = missing, intrinsics K (3, 3), the object mask (H, W) bool and, optionally, the
    view's `StandardisedColours`, from which `point_colours` (N, 3) are read."""

    points: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    mask: np.ndarray
    colours: StandardisedColours | None = None

    @cached_property
    def point_colours(self) -> np.ndarray | None:
        """(N, 3) standardised colours at the pixels the points come from (None without colours)."""
        if self.colours is None or len(self.points) == 0:
            return None
        H, W = self.depth.shape
        uv = np.clip(np.rint(project(self.points, self.K)).astype(np.int64), 0, [W - 1, H - 1])
        return self.colours[uv[:, 1], uv[:, 0]]


def one_way_consistency(Ts: np.ndarray, src: DepthEvidence, dst: DepthEvidence, tolerance: float,
                        colour_weight: float = 0.0, colour_sigma: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """For each of S poses (S, 4, 4): the share of src's points that, moved into dst's camera, land on
    dst's observed object surface (|z - depth| < tolerance mm, inside dst's mask), and the share that land
    in dst's free space (z < depth - tolerance), both over all src points -> two (S,) arrays. With
    colour_weight c > 0 and colours in both views, a point on the surface counts (1 - c) + c x its colour
    agreement exp(-d^2 / 2 colour_sigma^2) instead of 1, d being the distance of the two standardised
    colours."""
    S, n = len(Ts), len(src.points)
    if n == 0:
        return np.zeros(S), np.zeros(S)
    moved = transform_points(Ts, src.points)  # (S, n, 3)
    H, W = dst.depth.shape
    z = moved[..., 2]
    uvw = moved @ dst.K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = np.rint(uvw[..., 0] / uvw[..., 2]), np.rint(uvw[..., 1] / uvw[..., 2])
    # in front of the camera and inside the image; a flat pixel index reads depth and mask in one gather
    valid = (z > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    pixel = np.where(valid, v * W + u, 0).astype(np.int64)
    observed = np.where(valid, dst.depth.ravel()[pixel], 0).astype(np.float64)
    seen = observed > 0
    on_surface = seen & (np.abs(z - observed) < tolerance) & dst.mask.ravel()[pixel]
    in_free_space = seen & (z < observed - tolerance)
    on = on_surface.sum(1).astype(np.float64)
    if colour_weight > 0 and src.point_colours is not None and dst.colours is not None:
        pose, point = np.nonzero(on_surface)
        hit = pixel[pose, point]
        d2 = np.sum((src.point_colours[point] - dst.colours[hit // W, hit % W]) ** 2, axis=1)
        agreement = np.bincount(pose, weights=np.exp(-d2 / (2 * colour_sigma**2)), minlength=S)
        on = (1 - colour_weight) * on + colour_weight * agreement
    return on / n, in_free_space.sum(1) / n


def consistency_scores(Ts: np.ndarray, anchor: DepthEvidence, query: DepthEvidence, tolerance: float,
                       free_space_weight: float, colour_weight: float = 0.0, colour_sigma: float = 1.0) -> np.ndarray:
    """(S,) symmetric depth-consistency scores of S poses T_aq (S, 4, 4), each in [-w, 1]: the mean over
    A -> Q (T) and Q -> A (T^-1) of (share on the observed object surface, colour-weighted, see
    `one_way_consistency`) - w (share in free space)."""
    (on_aq, free_aq), (on_qa, free_qa) = map_threads(
        lambda poses, src, dst: one_way_consistency(poses, src, dst, tolerance, colour_weight, colour_sigma),
        (Ts, invert_T(Ts)), (anchor, query), (query, anchor))
    return 0.5 * ((on_aq - free_space_weight * free_aq) + (on_qa - free_space_weight * free_qa))


def best_verified(Ts: np.ndarray, anchor: DepthEvidence, query: DepthEvidence, tolerance: float,
                  free_space_weight: float, colour_weight: float = 0.0,
                  colour_sigma: float = 1.0) -> tuple[int, np.ndarray]:
    """Index of the best of S hypotheses (S, 4, 4) by `consistency_scores`, and the (S,) scores."""
    scores = consistency_scores(Ts, anchor, query, tolerance, free_space_weight, colour_weight, colour_sigma)
    return int(np.argmax(scores)), scores


def flipped_hypotheses(Ts: np.ndarray, points_a: np.ndarray) -> np.ndarray:
    """For each hypothesis (S, 4, 4), the three poses turned by 180 degrees about the principal axes of the
    moved anchor points (N, 3) through their centroid -> (3 S, 4, 4).

    Shape descriptors of nearly symmetric objects (boxes, bottles, shoes) often agree on a pose and on its
    flip; the solver then proposes only one of the two, and verification must see both to choose."""
    flips = []
    for T in Ts:
        moved = transform_points(T, points_a)
        centre = moved.mean(0)
        axes = np.linalg.svd(moved - centre, full_matrices=False)[2]
        for e in axes:
            R = 2.0 * np.outer(e, e) - np.eye(3)
            F = np.eye(4)
            F[:3, :3], F[:3, 3] = R, centre - R @ centre
            flips.append(F @ T)
    return np.stack(flips) if flips else np.zeros((0, 4, 4))
