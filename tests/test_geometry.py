"""Geometry core: projection round trips, Kabsch / Umeyama, relative poses."""
import numpy as np
import pytest

from oryon import geometry as g
from oryon.errors import OryonInputError


def random_T(rng):
    R = g.axis_angle_to_R(rng.normal(size=3), rng.uniform(0, np.pi))
    return g.make_T(R, rng.uniform(-200, 200, 3))


def test_backproject_project_round_trip():
    K = g.make_K(600, 610, 320, 240)
    depth = np.full((48, 64), 750.0, np.float32)
    depth[:5] = 0
    pts, uv = g.backproject(depth, K)
    assert len(pts) == 43 * 64 and np.allclose(pts[:, 2], 750)
    assert np.allclose(g.project(pts, K), uv, atol=1e-9)


def test_kabsch_and_umeyama_recover_transform():
    rng = np.random.default_rng(0)
    T = random_T(rng)
    src = rng.uniform(-50, 50, (30, 3))
    dst = g.transform_points(T, src)
    assert np.allclose(g.kabsch(src, dst), T, atol=1e-9)
    T_s, s = g.umeyama(src, 2.0 * dst)
    assert s == pytest.approx(2.0)


def test_relative_pose_maps_anchor_points_to_query():
    rng = np.random.default_rng(1)
    T_a, T_q = random_T(rng), random_T(rng)
    model = rng.uniform(-30, 30, (10, 3))
    T_aq = g.relative_pose(T_a, T_q)
    assert np.allclose(g.transform_points(T_aq, g.transform_points(T_a, model)), g.transform_points(T_q, model))
    assert np.allclose(g.invert_T(T_a) @ T_a, np.eye(4))
    assert g.rotation_error_deg(g.axis_angle_to_R([0, 0, 1], np.pi / 6), np.eye(3)) == pytest.approx(30)


def test_look_at_points_camera_at_target():
    T_c2w = g.look_at(np.array([0.0, -500, 300]), np.zeros(3))
    target_cam = g.transform_points(g.invert_T(T_c2w), np.zeros((1, 3)))[0]
    assert np.allclose(target_cam[:2], 0, atol=1e-9) and target_cam[2] > 0


@pytest.mark.parametrize("K", [np.eye(2), np.full((3, 3), np.nan), g.make_K(-1, 1, 0, 0), np.ones((3, 3))])
def test_check_K_rejects_bad_intrinsics(K):
    with pytest.raises(OryonInputError):
        g.check_K(K)


def test_depth_smoothing_averages_noise_within_a_surface_and_keeps_edges_and_holes():
    from oryon.geometry import smooth_depth

    depth = np.full((60, 80), 800.0, np.float32)
    depth[:, 40:] = 600.0  # a step of 200 mm: an object's outline
    noisy = depth + np.random.default_rng(0).normal(0, 3, depth.shape).astype(np.float32)
    noisy[10, 10] = 0.0  # a hole
    out = smooth_depth(noisy, 8.0)
    inner = np.ones(depth.shape, bool)
    inner[:, 37:43] = False
    inner[10, 10] = False
    assert np.std((out - depth)[inner]) < 0.5 * np.std((noisy - depth)[inner])
    assert out[10, 10] == 0.0 and np.abs(out[11, 10] - 800) < 10  # the hole stays, its neighbours ignore it
    assert np.all(np.abs(out[:, 39] - 800) < 10) and np.all(np.abs(out[:, 40] - 600) < 10)  # no mixing across the step


def test_masked_points_are_made_once_per_mask_content_and_view():
    K = g.make_K(600, 610, 32, 24)
    depth = np.full((48, 64), 750.0, np.float32)
    mask = np.zeros((48, 64), bool)
    mask[10:20, 10:30] = True
    cache: dict = {}
    first = g.masked_points(depth, K, mask, 0, cache)
    assert np.array_equal(first, g.backproject(depth, K, mask)[0])
    assert g.masked_points(depth, K, mask.copy(), 0, cache) is first  # equal content: the cached points
    assert g.masked_points(depth, K, mask, 1, cache) is not first  # the other view has its own entry
    other = mask.copy()
    other[30, 40] = True
    assert len(g.masked_points(depth, K, other, 0, cache)) == len(first) + 1
    assert len(cache) == 3
