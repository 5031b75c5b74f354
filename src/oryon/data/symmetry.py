"""Symmetries of an object's shape (BOP ``symmetries_continuous`` / ``symmetries_discrete``), found on
surface samples."""
from __future__ import annotations

import numpy as np

from oryon.geometry import axis_angle_to_R, make_T

# A high quantile, not the maximum: sampling noise stays out, but a handle (a few % of the surface)
# that a turn moves into empty space still counts.
GAP_QUANTILE = 0.98
GAP_FACTOR = 1.5         # a turned sample may lie this much further from the surface than an unturned one
DIAMETER_SLACK = 0.002   # plus this share of the diameter (mm), for tessellation
CONTINUOUS_STEP_DEG = 30  # continuous about z when the turns by 30, 60, .., 330 deg all are symmetries
SAMPLES = 4000           # surface points per sample


def find_symmetries(points: np.ndarray, points_b: np.ndarray, diameter: float) -> dict:
    """BOP symmetry fields of a shape from two independent (N, 3) surface samples (mm, box centre at 0).

    A rotation R is a symmetry when the gap from R(points_b) to `points` (its GAP_QUANTILE quantile of
    nearest-neighbour distances) is no larger than GAP_FACTOR x the gap between the two unrotated samples
    plus DIAMETER_SLACK x the diameter, i.e. the surface maps onto itself. Continuous about z when every
    turn by a multiple of CONTINUOUS_STEP_DEG is; otherwise the 180 deg turns about x / y / z that are.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    gap = lambda R: np.quantile(tree.query(points_b @ R.T)[0], GAP_QUANTILE)  # noqa: E731
    thr = GAP_FACTOR * gap(np.eye(3)) + DIAMETER_SLACK * diameter
    is_sym = lambda R: gap(R) <= thr  # noqa: E731
    z = np.array([0.0, 0.0, 1.0])
    if all(is_sym(axis_angle_to_R(z, np.radians(a))) for a in range(CONTINUOUS_STEP_DEG, 360, CONTINUOUS_STEP_DEG)):
        return {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    syms = [make_T(R, np.zeros(3)).reshape(-1).tolist()
            for R in (axis_angle_to_R(a, np.pi) for a in np.eye(3)) if is_sym(R)]
    return {"symmetries_discrete": syms} if syms else {}
