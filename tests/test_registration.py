import importlib.util
from pathlib import Path

import numpy as np
import pytest

from oryon.errors import OryonInputError
from oryon.geometry import axis_angle_to_R, make_T, transform_points
from oryon.registration import (
    RegistrationConfig,
    RegistrationResult,
    icp_refine,
    ransac_kabsch,
    register,
    spectral_registration,
)

# The benchmark script owns the synthetic problem generator: load it from its file.
_spec = importlib.util.spec_from_file_location(
    "bench_registration", Path(__file__).resolve().parents[1] / "scripts" / "bench_registration.py"
)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _assert_pose(T_est, T_gt, rot_deg=2.0, trans_mm=5.0):
    assert T_est is not None
    rot, trans = bench.pose_errors(T_est, T_gt)
    assert rot < rot_deg and trans < trans_mm, (rot, trans)


@pytest.mark.parametrize("solver", [spectral_registration, ransac_kabsch])
def test_exact_correspondences(solver):
    P_a, P_q, T, _ = bench.synthetic_correspondences(100, 0.0, np.random.default_rng(1), noise=0.0)
    res = solver(P_a, P_q)
    np.testing.assert_allclose(res.T, T, atol=1e-6)
    assert res.inliers.all() and res.reason is None and res.confidence == pytest.approx(1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spectral_80_percent_outliers(seed):
    P_a, P_q, T, inl = bench.synthetic_correspondences(200, 0.8, np.random.default_rng(seed))
    res = spectral_registration(P_a, P_q)
    _assert_pose(res.T, T)
    # nearly every true inlier is found; chance outliers within 10 mm may join
    assert (res.inliers & inl).sum() >= 0.95 * inl.sum()
    assert 0 < res.confidence < 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_50_percent_outliers(seed):
    P_a, P_q, T, _ = bench.synthetic_correspondences(200, 0.5, np.random.default_rng(seed))
    _assert_pose(ransac_kabsch(P_a, P_q, seed=seed).T, T)


def test_ransac_deterministic_for_a_seed():
    P_a, P_q, _, _ = bench.synthetic_correspondences(100, 0.6, np.random.default_rng(3))
    np.testing.assert_array_equal(ransac_kabsch(P_a, P_q, seed=7).T, ransac_kabsch(P_a, P_q, seed=7).T)


def test_ransac_on_unrelated_points_reports_nothing_and_warns_nothing():
    """Matches that hold no pose (not one inlier in any fit) end the sampling without a numpy warning
    in the user's output, and give confidence 0."""
    import warnings

    rng = np.random.default_rng(0)
    P_a, P_q = rng.uniform(0, 1000, (200, 3)), rng.uniform(0, 1000, (200, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = ransac_kabsch(P_a, P_q, threshold=1.0)
    assert result.confidence == 0.0


def test_confidence_drops_with_outliers():
    rng = np.random.default_rng(4)
    clean = spectral_registration(*bench.synthetic_correspondences(200, 0.0, rng)[:2])
    noisy = spectral_registration(*bench.synthetic_correspondences(200, 0.8, rng)[:2])
    assert clean.confidence > 0.9 > noisy.confidence > 0.3


@pytest.mark.parametrize("solver", ["spectral", "ransac"])
def test_two_points_fail_without_exception(solver):
    P = np.array([[0.0, 0.0, 500.0], [10.0, 0.0, 500.0]])
    res = register(P, P + 5.0, RegistrationConfig(solver=solver, icp=False, verify=False))
    assert isinstance(res, RegistrationResult)
    assert res.T is None and not res.success and res.confidence == 0.0
    assert res.reason == "too few correspondences (2 < 3)"
    assert res.inliers.shape == (2,) and not res.inliers.any()


def test_inconsistent_correspondences_fail():
    # three correspondences whose pairwise distances all disagree by > 10 mm: no rigid motion explains any pair
    P_a = np.array([[0.0, 0, 500], [100, 0, 500], [0, 100, 500]])
    P_q = np.array([[0.0, 0, 500], [300, 0, 500], [0, 20, 500]])
    res = spectral_registration(P_a, P_q)
    assert res.T is None and res.reason


@pytest.mark.parametrize("solver", [spectral_registration, ransac_kabsch])
def test_collinear_points_fail(solver):
    P_a = np.linspace(0.0, 100.0, 12)[:, None] * [1.0, 0.5, 0.2] + [0.0, 0.0, 500.0]
    T = make_T(axis_angle_to_R([0, 0, 1], 0.5), [10.0, 0.0, 0.0])
    res = solver(P_a, transform_points(T, P_a))
    assert res.T is None and res.reason.startswith(("degenerate", "all samples degenerate"))


def test_bad_inputs_raise():
    with pytest.raises(OryonInputError):
        register(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(OryonInputError):
        register(np.full((5, 3), np.nan), np.zeros((5, 3)))
    with pytest.raises(OryonInputError):
        RegistrationConfig(solver="magsac")
    with pytest.raises(OryonInputError):
        register(np.zeros((5, 3)), np.zeros((5, 3)), RegistrationConfig(icp=True))


def _partial_views(rng):
    """Two overlapping parts of a dense box surface (each misses one face), the second moved by a known pose."""
    cloud = bench.box_surface(6000, rng)
    local = cloud - bench.OBJECT_CENTRE
    T = make_T(axis_angle_to_R([0.2, 1.0, 0.3], 0.7), [30.0, -20.0, 40.0])
    src = cloud[local[:, 0] < bench.BOX_HALF[0] - 1e-6]            # no +x face
    seen_q = cloud[local[:, 1] < bench.BOX_HALF[1] - 1e-6]         # no +y face
    return src, transform_points(T, seen_q) + rng.normal(0, 0.5, seen_q.shape), T


@pytest.mark.parametrize("point_to_plane", [False, True])
def test_icp_improves_a_perturbed_pose(point_to_plane):
    rng = np.random.default_rng(5)
    src, dst, T = _partial_views(rng)
    # 4 deg about the object centre and 5 mm off
    R = axis_angle_to_R([1.0, -0.5, 0.2], np.radians(4.0))
    T_init = T @ make_T(R, bench.OBJECT_CENTRE - R @ bench.OBJECT_CENTRE + [4.0, -3.0, 0.0])
    rot0, trans0 = bench.pose_errors(T_init, T)
    rot1, trans1 = bench.pose_errors(icp_refine(T_init, src, dst, point_to_plane=point_to_plane), T)
    assert rot1 < 0.5 * rot0 and trans1 < 0.5 * trans0 and rot1 < 1.0 and trans1 < 2.0, (rot0, trans0, rot1, trans1)


@pytest.mark.parametrize("point_to_plane", [False, True])
def test_icp_on_a_batch_refines_each_pose_as_alone(point_to_plane):
    rng = np.random.default_rng(7)
    src, dst, T = _partial_views(rng)
    starts = np.stack([T @ make_T(axis_angle_to_R(rng.normal(size=3), np.radians(a)), rng.normal(0, 4, 3))
                       for a in (1.0, 3.0, 6.0, 25.0)])  # the last one too far off to converge
    batch = icp_refine(starts, src, dst, max_points=800, point_to_plane=point_to_plane)
    assert batch.shape == starts.shape
    for start, refined in zip(starts, batch):
        np.testing.assert_allclose(refined, icp_refine(start, src, dst, max_points=800,
                                                       point_to_plane=point_to_plane), atol=1e-6)


def test_register_with_icp():
    rng = np.random.default_rng(6)
    src, dst, T = _partial_views(rng)
    P_a = src[rng.choice(len(src), 60, replace=False)]
    P_q = transform_points(T, P_a) + rng.normal(0, 3.0, P_a.shape)  # coarse matches
    res = register(P_a, P_q, RegistrationConfig(icp=True, verify=False), cloud_a=src, cloud_q=dst)
    _assert_pose(res.T, T, rot_deg=1.0, trans_mm=2.0)
    assert res.success and res.inliers.sum() >= 50


@pytest.mark.parametrize("point_to_plane", [False, True])
def test_a_large_icp_batch_in_two_threads_equals_one_thread(monkeypatch, point_to_plane):
    """The halves of a batch run in two threads (oryon.parallel); the poses must not depend on it."""
    import oryon.parallel

    rng = np.random.default_rng(8)
    src, dst, T = _partial_views(rng)
    starts = np.stack([T @ make_T(axis_angle_to_R(rng.normal(size=3), np.radians(a)), rng.normal(0, 4, 3))
                       for a in np.linspace(1.0, 12.0, 9)])
    refined = {}
    for workers in (2, 1):
        monkeypatch.setattr(oryon.parallel, "WORKERS", workers)
        refined[workers] = icp_refine(starts, src, dst, max_iterations=10, max_points=500,
                                      point_to_plane=point_to_plane)
    np.testing.assert_array_equal(refined[2], refined[1])
