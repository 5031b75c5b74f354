"""Shape-aware matching: FPFH invariance, depth-consistency verification, shape vs visual matches on a
rendered plain-coloured object, and the FPFH + RANSAC + ICP baseline."""
import numpy as np
import pytest

from conftest import requires_catalogs
from oryon.baselines.fpfh import fpfh_registration
from oryon.data import synth
from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.data.scenes import SynthConfig
from oryon.demo import load_example, pose_error
from oryon.descriptors import GeometricConfig, ObjectCloud, object_cloud, object_clouds, point_descriptors
from oryon.data.images import resize_mask
from oryon.geometry import axis_angle_to_R, backproject, make_K, make_T, subsample, transform_points
from oryon.matching import MatchingConfig, match_features, match_points
from oryon.pipeline import EVIDENCE_POINTS, OryonPipeline
from oryon.registration import DepthEvidence, RegistrationConfig, register
from oryon.registration.verify import best_verified, flipped_hypotheses, StandardisedColours

K = make_K(500.0, 500.0, 160.0, 120.0)


def _bumpy_surface(n: int = 2500, seed: int = 0) -> np.ndarray:
    """(n, 3) points of a curved, bumpy 200 x 200 mm patch 500 mm in front of the camera."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-100, 100, (n, 2))
    z = 500 + 0.004 * (xy ** 2).sum(1) + 15 * np.sin(xy[:, 0] / 25) * np.cos(xy[:, 1] / 30)
    return np.column_stack([xy, z])


def test_fpfh_is_invariant_to_a_rigid_motion():
    points = _bumpy_surface()
    centre = points.mean(0)
    R = axis_angle_to_R(np.array([0.3, 1.0, 0.2]), np.radians(35))
    T = make_T(R, centre - R @ centre + np.array([20.0, -10, 40]))
    voxel = 0.1  # far below the point spacing: every point is kept as it is, so points correspond
    cfg = GeometricConfig(outlier_neighbours=0, normal_radius=100, feature_radius=250)  # 10 and 25 mm
    before = object_cloud(points, K, voxel, cfg)
    after = object_cloud(transform_points(T, points), K, voxel, cfg)
    assert len(before) == len(after) == len(points)
    # voxel filtering reorders points: pair them by position
    order = np.argsort(np.linalg.norm(transform_points(T, before.points)[:, None] - after.points[None], axis=2), axis=1)[:, 0]
    assert np.allclose(transform_points(T, before.points), after.points[order], atol=1e-6)
    cos = (point_descriptors(before, "geometric") * point_descriptors(after, "geometric")[order]).sum(1)
    assert np.median(cos) > 0.999 and np.mean(cos > 0.99) > 0.95  # a few boundary points see other neighbours


def _evidence(view, mask):
    return DepthEvidence(subsample(backproject(view.depth, view.K, mask)[0], EVIDENCE_POINTS, 0), view.depth, view.K, mask)


def _example_masks():
    anchor, query, info = load_example()
    from oryon.data.bop import read_mask
    from oryon.demo import example_dir

    d = example_dir()
    return anchor, query, info, read_mask(d / "anchor_mask_gt.png"), read_mask(d / "query_mask_gt.png")


def test_verification_picks_the_true_pose_among_hypotheses():
    anchor, query, info, mask_a, mask_q = _example_masks()
    T_gt = np.asarray(info["T_aq_gt"])
    ev_a, ev_q = _evidence(anchor, mask_a), _evidence(query, mask_q)
    centre = transform_points(T_gt, ev_a.points).mean(0)
    wrong = []
    for axis, deg, shift in (((0, 0, 1), 180, 0), ((1, 0, 0), 90, 0), ((0, 1, 0), 30, 0), ((0, 0, 1), 0, 40)):
        R = axis_angle_to_R(np.asarray(axis, float), np.radians(deg))
        wrong.append(make_T(R, centre - R @ centre + np.array([shift, 0, 0])) @ T_gt)
    hypotheses = np.stack(wrong[:2] + [T_gt] + wrong[2:])
    best, scores = best_verified(hypotheses, ev_a, ev_q, tolerance=10.0, free_space_weight=1.0)
    assert best == 2 and scores[2] > scores.max(initial=-1, where=np.arange(5) != 2) + 0.1
    # the flips of a hypothesis include the pose turned about the object's main axes
    assert flipped_hypotheses(T_gt[None], ev_a.points).shape == (3, 4, 4)


def test_verification_scores_do_not_depend_on_threads(monkeypatch):
    """The two directions of the score run in two threads (oryon.parallel): the same scores in one."""
    import oryon.parallel

    anchor, query, info, mask_a, mask_q = _example_masks()
    T_gt = np.asarray(info["T_aq_gt"])
    rng = np.random.default_rng(3)
    hypotheses = np.stack([make_T(axis_angle_to_R(rng.normal(size=3), np.radians(a)), rng.normal(0, 5, 3)) @ T_gt
                           for a in (0.0, 5.0, 20.0, 90.0)])
    scores = {}
    for workers in (2, 1):
        monkeypatch.setattr(oryon.parallel, "WORKERS", workers)
        scores[workers] = best_verified(hypotheses, _evidence(anchor, mask_a), _evidence(query, mask_q),
                                        tolerance=10.0, free_space_weight=1.0)[1]
    np.testing.assert_array_equal(scores[2], scores[1])


def _two_colour_card(T_aq: np.ndarray, gain: float = 1.0, offset: float = 0.0):
    """A 200 x 100 mm card, red on its left half and blue on its right, 500 mm in front of the camera
    (anchor frame), seen moved by T_aq (a motion in its plane) before a wall at 800 mm: rgb (H, W, 3)
    uint8 with the light's gain and offset, depth (H, W) mm and the card's mask, ray-cast per pixel."""
    H, W = 240, 320
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    on_card_plane = np.stack([(u - K[0, 2]) / K[0, 0] * 500, (v - K[1, 2]) / K[1, 1] * 500, np.full_like(u, 500)], -1)
    in_anchor = transform_points(np.linalg.inv(T_aq), on_card_plane.reshape(-1, 3)).reshape(H, W, 3)
    mask = (np.abs(in_anchor[..., 0]) < 100) & (np.abs(in_anchor[..., 1]) < 50)
    depth = np.where(mask, 500.0, 800.0)
    colour = np.where((in_anchor[..., 0] < 0)[..., None], [200, 40, 30], [30, 60, 190])
    rgb = np.where(mask[..., None], colour, [120, 120, 120]) * gain + offset
    return np.clip(rgb, 0, 255).astype(np.uint8), depth, mask


def test_colour_verification_tells_a_pose_from_its_shape_twin_under_other_light():
    centre = np.array([0.0, 0.0, 500.0])

    def about_centre(deg: float) -> np.ndarray:  # a turn in the card's plane about its centre
        R = axis_angle_to_R(np.array([0.0, 0, 1]), np.radians(deg))
        return make_T(R, centre - R @ centre)

    T_gt = make_T(np.eye(3), np.array([20.0, -10, 0])) @ about_centre(30)
    twin = T_gt @ about_centre(180)  # the same card in the same place, its colours swapped
    evidence = []
    for T, gain, offset in ((np.eye(4), 1.0, 0.0), (T_gt, 0.6, 30.0)):  # the query under dimmer, warmer light
        rgb, depth, mask = _two_colour_card(T, gain, offset)
        points = subsample(backproject(depth, K, mask)[0], EVIDENCE_POINTS, 0)
        evidence.append(DepthEvidence(points, depth, K, mask, StandardisedColours(rgb, mask)))
    hypotheses = np.stack([twin, T_gt])
    _, depth_only = best_verified(hypotheses, *evidence, tolerance=10.0, free_space_weight=1.0)
    assert depth_only[1] > 0.9 and abs(depth_only[0] - depth_only[1]) < 0.02  # shape cannot tell them apart
    best, scores = best_verified(hypotheses, *evidence, tolerance=10.0, free_space_weight=1.0,
                                 colour_weight=0.75, colour_sigma=0.5)
    assert best == 1 and scores[1] > scores[0] + 0.3 and scores[1] > 0.85


def test_point_matches_both_directions_add_each_query_points_nearest_neighbour():
    rng = np.random.default_rng(0)
    desc_q = rng.normal(size=(50, 33))
    desc_a = desc_q[:40] + 0.05 * rng.normal(size=(40, 33))  # A sees 40 of Q's 50 points
    cloud = lambda n: ObjectCloud(rng.normal(size=(n, 3)), np.zeros((n, 3)), np.zeros((n, 33)),  # noqa: E731
                                  rng.uniform(0, 100, (n, 2)), 1.0)
    cloud_a, cloud_q = cloud(40), cloud(50)
    unit = lambda d: d / np.linalg.norm(d, axis=1, keepdims=True)  # noqa: E731
    pairs = {}
    for both in (False, True):
        cfg = MatchingConfig(geometric=GeometricConfig(both_directions=both, max_matches=1000))
        m = match_points(unit(desc_a), unit(desc_q), cloud_a, cloud_q, cfg)
        ia = [int(np.flatnonzero((cloud_a.points == p).all(1))[0]) for p in m.P_a]
        iq = [int(np.flatnonzero((cloud_q.points == p).all(1))[0]) for p in m.P_q]
        pairs[both] = set(zip(ia, iq))
        assert len(pairs[both]) == len(m)  # no pair twice
    assert pairs[False] == {(i, i) for i in range(40)}  # A -> Q: every anchor point to its twin
    assert pairs[False] < pairs[True] and {q for _, q in pairs[True]} == set(range(50))  # plus Q -> A


def test_fpfh_baseline_and_shape_pipeline_recover_the_example_pose():
    anchor, query, info, mask_a, mask_q = _example_masks()
    T_gt, centre = np.asarray(info["T_aq_gt"]), np.asarray(info["T_m2c_anchor"])[:3, 3]
    _, reg = fpfh_registration(anchor.depth, anchor.K, mask_a, query.depth, query.K, mask_q)
    assert reg.success
    r_err, t_err = pose_error(reg.T, T_gt, centre)
    assert r_err < 10 and t_err < 20
    pipe = OryonPipeline.from_pretrained("lite", overrides=["matching.descriptor=geometric", "registration.verify=true",
                                                            "registration.icp=true", "registration.solver=ransac",
                                                            "registration.ransac_iterations=20000"])
    result = pipe(anchor, query, info["prompt"], masks=(mask_a, mask_q))
    assert result.ok and result.matches.P_a is not None
    r_err, t_err = pose_error(result.T_aq, T_gt, centre)
    assert r_err < 5 and t_err < 10
    assert 0.3 < result.confidence <= 1.0  # the depth-consistency score of the chosen pose


CFG = SynthConfig(width=640, height=480, views_per_scene=2, objects_per_scene=(4, 4), min_scenes=2,
                  pairs_per_scene=4, min_matches_train=50, min_px_visib=400, layout_radius_mm=200)


@pytest.fixture(scope="module")
def mug_pair(catalog_models, tmp_path_factory):
    out = tmp_path_factory.mktemp("shape")
    synth.synthesize(out, "train", 8, seed=3, config=CFG, progress=False, models_from=catalog_models)
    ds = BopDataset(out, "train")
    mug = next(i for i, o in ds.objects.items() if "mug" in o["name"].lower())
    pairs = [p for p in load_pairs(pairs_path(out, "train")) if p.obj_id == mug]
    if not pairs:
        pytest.fail("the rendered split has no mug pair")
    return ds, pairs


@requires_catalogs
def test_shape_descriptors_find_more_correct_matches_than_visual_on_a_plain_object(mug_pair):
    """Summed over the rendered pairs of the mug (one colour, no texture): matches within 10 mm of the GT."""
    ds, pairs = mug_pair
    pipe = OryonPipeline.from_pretrained("lite")
    counts = [_correct_matches(ds, pair, pipe) for pair in pairs]
    total = {k: sum(c[k] for c in counts) for k in counts[0]}
    assert total["geometric"] > total["visual"] and total["fused"] > total["visual"], counts


def _correct_matches(ds, pair, pipe) -> dict:
    view_a, view_q = ds.view(pair.scene_a, pair.im_a), ds.view(pair.scene_q, pair.im_q)
    mask_a = ds.mask_visib(pair.scene_a, pair.im_a, pair.gt_idx_a)
    mask_q = ds.mask_visib(pair.scene_q, pair.im_q, pair.gt_idx_q)
    T_gt = np.asarray(pair.T_aq)
    net, _ = pipe._network(view_a, view_q, pair.prompt)

    def correct(matches):
        from oryon.matching import lift_matches

        P_a, P_q, _ = lift_matches(matches, view_a.depth, view_a.K, view_q.depth, view_q.K)
        return int((np.linalg.norm(transform_points(T_gt, P_a) - P_q, axis=1) < 10).sum())

    cells_a, cells_q = resize_mask(mask_a, net["prob_a"].shape), resize_mask(mask_q, net["prob_q"].shape)
    visual = match_features(net["feats_a"], net["feats_q"], cells_a, cells_q, view_a.size, view_q.size)
    cfg = MatchingConfig()
    cloud_a, cloud_q = object_clouds(view_a.depth, view_a.K, mask_a, view_q.depth, view_q.K, mask_q, cfg.geometric)
    counts = {"visual": correct(visual)}
    for kind in ("geometric", "fused"):
        desc = [point_descriptors(c, kind, 0.5, net[f], v.size)
                for c, v, f in ((cloud_a, view_a, "feats_a"), (cloud_q, view_q, "feats_q"))]
        counts[kind] = correct(match_points(desc[0], desc[1], cloud_a, cloud_q, cfg))
    return counts


def test_verification_needs_evidence_and_ransac_keeps_distinct_hypotheses():
    rng = np.random.default_rng(0)
    P_a = rng.uniform(-50, 50, (200, 3)) + [0, 0, 500]
    T = make_T(axis_angle_to_R(np.array([0, 1.0, 0]), 0.5), np.array([10.0, 0, 20]))
    P_q = transform_points(T, P_a)
    P_q[100:] = rng.uniform(-50, 50, (100, 3)) + [0, 0, 500]  # half outliers
    from oryon.errors import OryonInputError

    with pytest.raises(OryonInputError, match="depth evidence"):
        register(P_a, P_q, RegistrationConfig(verify=True, icp=False))
    from oryon.registration import ransac_kabsch

    res = ransac_kabsch(P_a, P_q, 5.0, 3000, num_hypotheses=5)
    assert res.success and np.allclose(res.T, T, atol=1e-6)
    # near-copies of one pose count once among the hypotheses a verification step sees
    from oryon.registration.result import distinct_best

    turn = make_T(axis_angle_to_R(np.array([1.0, 0, 0]), np.radians(30)), np.zeros(3))
    near = make_T(np.eye(3), np.array([1.0, 0, 0]))
    Ts = np.stack([T, T, near @ T, turn @ T])
    assert list(distinct_best(Ts, np.array([4.0, 3, 2, 1]), P_a, 5.0, 3)) == [0, 3]
