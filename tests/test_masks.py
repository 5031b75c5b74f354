"""Mask diagnosis (hit / partial / miss / empty) and depth-aware mask refinement, on a rendered scene
where objects touch each other and the table."""
import cv2
import numpy as np
import pytest

from conftest import requires_catalogs
from oryon.config import PipelineConfig, apply_overrides
from oryon.data import bop
from oryon.data.meshes import load_render_model
from oryon.data.rendering import Renderer
from oryon.data.scenes import SceneSpec, SynthConfig, build_room, render_scene, sample_lighting
from oryon.data.view import View
from oryon.errors import OryonInputError
from oryon.geometry import invert_T, look_at, make_K, make_T
from oryon.mask_refine import MaskRefineConfig, refine_mask, refine_pair, refine_pair_hypotheses, rgbd_segments
from oryon.metrics import (mask_iou, mask_outcome, mask_outcome_table, pair_mask_outcomes,
                           summarize_mask_outcomes)
from oryon.pipeline import OryonPipeline

CFG = SynthConfig(width=320, height=240, shadows=False)


def _touching_scene(models_dir, ids, elevation_deg, azimuth_deg, seed=0):
    """Objects `ids` in a row along x on the table, each footprint touching the next; one view of them.

    Returns the SceneView (rgb, depth, K, visible masks per object)."""
    info = bop.read_models_info(models_dir / "models_info.json")
    sizes = [np.array([info[i]["size_x"], info[i]["size_y"], info[i]["size_z"]]) for i in ids]
    x, poses = 0.0, []
    for s in sizes:
        poses.append(make_T(np.eye(3), [x + s[0] / 2, 0.0, s[2] / 2]))
        x += s[0]  # the next one starts where this one ends: the footprints touch
    for T in poses:
        T[0, 3] -= x / 2
    rng = np.random.default_rng(seed)
    room, table = build_room(rng, CFG)
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    target = np.array([0.0, 0.0, 40.0])
    eye = target + 450.0 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    K = make_K(300.0, 300.0, (CFG.width - 1) / 2, (CFG.height - 1) / 2)
    spec = SceneSpec(list(ids), poses, room, table, sample_lighting(rng), K, [invert_T(look_at(eye, target))])
    render = {i: load_render_model(models_dir, i) for i in ids}
    depth_models = {i: bop._load_mesh(str(bop.model_path(models_dir, i))) for i in ids}
    return render_scene(spec, render, depth_models, CFG, rng, Renderer())[0]


@pytest.fixture(scope="module")
def scene(catalog_models):
    # mug (1), wine bottle (3), medicine box (4) side by side, touching, seen from the front and above
    return _touching_scene(catalog_models, [1, 3, 4], elevation_deg=35.0, azimuth_deg=-90.0)


def _partial_blob(mask: np.ndarray, keep_fraction: float) -> np.ndarray:
    """A probability map that covers only the left `keep_fraction` of the mask's columns (0.9 there,
    0.05 elsewhere): the network found part of the object."""
    cols = np.nonzero(mask.any(axis=0))[0]
    cut = cols[0] + keep_fraction * (cols[-1] - cols[0])
    prob = np.full(mask.shape, 0.05, np.float32)
    prob[mask & (np.arange(mask.shape[1])[None, :] <= cut)] = 0.9
    return prob


pytestmark = requires_catalogs


def _view(scene) -> View:
    return View(scene.rgb, scene.depth, scene.K)


def test_segments_split_touching_objects_from_each_other_and_the_table(scene):
    seg = rgbd_segments(scene.depth, scene.K, MaskRefineConfig())
    table = seg.plane
    for k, visib in enumerate(scene.masks_visib):
        assert (table & visib).sum() < 0.05 * visib.sum(), "the plane takes no more than an object's base"
        labels, counts = np.unique(seg.labels[visib], return_counts=True)
        main = labels[np.argmax(counts)]
        assert main >= 0 and counts.max() >= 0.5 * visib.sum()
        others = np.zeros_like(visib)
        for j, m in enumerate(scene.masks_visib):
            if j != k:
                others |= m
        # the object's main segment stays off its touching neighbours and the table
        in_main = seg.labels == main
        assert (in_main & others).sum() < 0.02 * in_main.sum()
        assert (in_main & ~visib).sum() < 0.05 * in_main.sum()


def _ball_on_a_table(radius: float, size=(240, 320)):
    """Depth (H, W) mm, K and the ball's pixels of a camera level with a table (300 mm below it) on which
    a ball of `radius` mm lies 1 m away, a wall 2.5 m away: ray-cast, no rendering."""
    H, W = size
    K = make_K(300.0, 300.0, (W - 1) / 2, (H - 1) / 2)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)  # z = 1
    down = rays[..., 1] > 1e-9
    depth = np.where(down, np.minimum(2500.0, 300.0 / np.where(down, rays[..., 1], 1.0)), 2500.0)
    centre = np.array([0.0, 300.0 - radius, 1000.0])
    b, rr = rays @ centre, np.sum(rays**2, -1)
    disc = b**2 - rr * (centre @ centre - radius**2)
    t = (b - np.sqrt(np.maximum(disc, 0.0))) / rr
    ball = (disc > 0) & (t > 0) & (t < depth)
    return np.where(ball, t, depth).astype(np.float32), K, ball


def test_a_large_object_is_no_scene_structure_but_a_wall_is():
    # a ball 480 mm across (as large as the largest catalog objects): its visible half spans a 3D box of
    # about 660 mm diagonal, which the session-11 bound (600 mm) took for a wall
    depth, K, ball = _ball_on_a_table(240.0)
    seg = rgbd_segments(depth, K, MaskRefineConfig())
    labels = seg.labels[ball]
    main = np.bincount(labels[labels >= 0]).argmax()
    points = seg.points[seg.labels == main]
    assert (labels == main).mean() > 0.95 and np.linalg.norm(np.ptp(points, axis=0)) > 600
    assert not seg.structure[main]
    rest = ~ball & ~seg.plane & (seg.labels >= 0)  # the wall (or the table, if RANSAC took the wall)
    assert rest.sum() > 0.2 * rest.size and seg.structure[np.bincount(seg.labels[rest]).argmax()]


@pytest.mark.parametrize("target", [1, 2])  # the wine bottle between mug and box, the box beside it
def test_refinement_recovers_the_whole_object_from_a_partial_blob(scene, target):
    visib = scene.masks_visib[target]
    prob = _partial_blob(visib, 0.4)
    raw = prob > 0.5
    refined = refine_mask(prob, _view(scene), 0.5)
    assert mask_iou(raw, visib) < 0.5  # the network's mask alone: a partial
    assert mask_iou(refined, visib) > 0.9
    neighbours = [m for j, m in enumerate(scene.masks_visib) if j != target]
    assert sum(int((refined & m).sum()) for m in neighbours) < 0.01 * visib.sum()


def test_refinement_drops_a_blob_that_spills_onto_a_touching_neighbour(scene):
    box, bottle = scene.masks_visib[2], scene.masks_visib[1]
    prob = _partial_blob(box, 0.6)
    spill = bottle & (np.cumsum(bottle[:, ::-1], axis=1)[:, ::-1] <= 6)  # the bottle's 6 columns nearest the box
    prob[spill] = 0.8
    raw = prob > 0.5
    assert (raw & bottle).sum() > 50
    refined = refine_mask(prob, _view(scene), 0.5)
    assert (refined & bottle).sum() < 0.1 * (raw & bottle).sum()
    assert mask_iou(refined, box) > 0.9


def test_refinement_keeps_the_network_mask_without_depth_or_probability(scene):
    view = _view(scene)
    empty = np.zeros(scene.depth.shape, np.float32)
    assert not refine_mask(empty, view, 0.5).any()
    prob = _partial_blob(scene.masks_visib[2], 0.5)
    no_depth = View(scene.rgb, np.zeros_like(scene.depth), scene.K)
    assert np.array_equal(refine_mask(prob, no_depth, 0.5), prob > 0.5)
    # a probability map at the network's coarser grid gives a mask at image size
    coarse = prob[::4, ::4]
    assert refine_mask(coarse, view, 0.5).shape == scene.depth.shape


def test_mask_refine_setting():
    assert PipelineConfig().mask_refine == "joint"  # validated on the seed-7 split (README)
    cfg = apply_overrides(PipelineConfig(), ["mask_refine=none", "mask_refinement.keep_threshold=0.4"])
    assert cfg.mask_refine == "none" and cfg.mask_refinement.keep_threshold == 0.4
    for bad in (["mask_refine=crf"], ["mask_refinement.keep_threshold=2"]):
        with pytest.raises(OryonInputError):
            apply_overrides(PipelineConfig(), bad)
    with pytest.raises(OryonInputError):
        PipelineConfig(mask_refine="crf")


def test_pipeline_applies_refinement_to_predicted_masks(scene):
    """predict_masks (the prior of every method) and __call__ return the refined network mask."""
    pipe = OryonPipeline.from_pretrained("lite")  # mask_refine=joint by default
    view = _view(scene)
    prob, _ = pipe.predict_probabilities(view, view, "wine bottle")
    smoothed = pipe.smoothed_views(view, view)  # refinement reads the depth the pipeline smooths
    assert not np.array_equal(smoothed[0].depth, view.depth)
    grounding = pipe.class_grounding()  # joint refinement reads the classifier's view of each hypothesis too
    expected = refine_pair((prob, prob), smoothed, pipe.cfg.mask_threshold, pipe.cfg.mask_refinement,
                           "wine bottle", lambda side, masks: grounding(smoothed[side].rgb, masks, "wine bottle"))
    mask_a, mask_q = pipe.predict_masks(view, view, "wine bottle")
    assert np.array_equal(mask_a, expected[0]) and np.array_equal(mask_q, expected[1])
    result = pipe(view, view, "wine bottle")
    assert np.array_equal(result.mask_a, expected[0]) and "mask_refine" in result.timings
    each = OryonPipeline(pipe.model, PipelineConfig(mask_refine="depth"))  # each view on its own
    alone = refine_mask(prob, smoothed[0], each.cfg.mask_threshold, each.cfg.mask_refinement)
    assert all(np.array_equal(m, alone) for m in each.predict_masks(view, view, "wine bottle"))
    plain = OryonPipeline(pipe.model, PipelineConfig(mask_refine="none"))  # the thresholded network mask
    H, W = scene.depth.shape
    thresholded = cv2.resize(prob, (W, H), interpolation=cv2.INTER_LINEAR) > plain.cfg.mask_threshold
    assert np.array_equal(plain.predict_masks(view, view, "wine bottle")[0], thresholded)


def test_mask_outcomes_on_the_rendered_scene(scene):
    mug, bottle, box = scene.masks_visib
    others = [mug, bottle]
    table = np.zeros_like(box)
    table[-30:, :] = True  # the bottom rows: table only
    assert not (table & (mug | bottle | box)).any()
    hit = mask_outcome(box, box, others)
    assert hit["outcome"] == "hit" and hit["on"] == "target" and hit["fractions"]["target"] == 1.0
    partial = mask_outcome(_partial_blob(box, 0.3) > 0.5, box, others)
    assert partial["outcome"] == "partial" and partial["on"] == "target"
    on_bottle = mask_outcome(bottle | (_partial_blob(box, 0.1) > 0.5), box, others)
    assert on_bottle["outcome"] == "miss" and on_bottle["on"] == "other object"
    assert 0 < on_bottle["fractions"]["target"] < 0.5 < on_bottle["fractions"]["other object"]
    on_table = mask_outcome(table, box, others)
    assert on_table["outcome"] == "miss" and on_table["on"] == "background"
    assert mask_outcome(box, box, [])["outcome"] == "hit"
    empty = mask_outcome(np.zeros_like(box), box, others)
    assert empty["outcome"] == "empty" and empty["on"] is None
    with pytest.raises(OryonInputError):
        mask_outcome(box, box, [mug[:10]])

    pairs = [pair_mask_outcomes(hit, hit) | {"AR": 0.8}, pair_mask_outcomes(hit, on_bottle) | {"AR": 0.2},
             pair_mask_outcomes(on_table, partial) | {"AR": 0.3, "failed": True},
             pair_mask_outcomes(empty, hit) | {"AR": 0.0}, {"AR": 0.5}]  # the last: an older run, skipped
    assert pairs[1]["mask_outcome"] == {"anchor": "hit", "query": "miss"}
    assert pairs[1]["mask_on"] == {"anchor": "target", "query": "other object"}
    assert [p.get("mask_outcome_pair") for p in pairs] == ["hit", "miss", "miss", "empty", None]
    summary = summarize_mask_outcomes(pairs)
    assert summary["views"] == {"hit": 4, "partial": 1, "miss": 2, "empty": 1,
                                "miss on other object": 1, "miss on background": 1}
    assert summary["pairs"]["hit"] == {"count": 1, "AR": pytest.approx(80.0)}
    assert summary["pairs"]["miss"] == {"count": 2, "AR": pytest.approx(10.0)}  # the failed pair scores 0
    assert summary["pairs"]["partial"] == {"count": 0, "AR": None}
    table_md = mask_outcome_table(summary)
    assert "| miss | 2 | 2 | 10.0 |" in table_md and "| partial | 1 | 0 | - |" in table_md


def _blob_on(masks, probs_per_object) -> np.ndarray:
    prob = np.full(masks[0].shape, 0.02, np.float32)
    for m, p in zip(masks, probs_per_object):
        prob[m] = p
    return prob


def test_joint_refinement_picks_the_object_the_other_view_also_shows(catalog_models, scene):
    # anchor: mug, wine bottle, box touching; the prompt names the bottle, but the network is surer of
    # the white mug beside it (a miss on a neighbour). Query: another scene, the bottle beside the
    # plate, seen from the other side, where the network finds the bottle.
    mug_a, bottle_a = scene.masks_visib[0], scene.masks_visib[1]
    prob_a = _blob_on(scene.masks_visib, [0.6, 0.45, 0.1])
    for seed in (0, 1, 2):  # in other rooms and light
        query = _touching_scene(catalog_models, [3, 2], elevation_deg=50.0, azimuth_deg=120.0, seed=seed)
        prob_q = _blob_on(query.masks_visib, [0.8, 0.15])
        views = (_view(scene), _view(query))
        assert mask_iou(refine_mask(prob_a, views[0], 0.5), mug_a) > 0.8  # on its own: the anchor's mask is the mug
        joint_a, joint_q = refine_pair((prob_a, prob_q), views, 0.5)
        assert mask_iou(joint_a, bottle_a) > 0.8 and mask_iou(joint_a, mug_a) < 0.05
        assert mask_iou(joint_q, query.masks_visib[0]) > 0.8
    # where both views agree on the object, joint gives what each view gives on its own
    prob_a = _blob_on(scene.masks_visib, [0.1, 0.8, 0.1])
    joint_a, _ = refine_pair((prob_a, prob_q), views, 0.5)
    assert mask_iou(joint_a, refine_mask(prob_a, views[0], 0.5)) > 0.95
    # a view without depth has no segments: both views keep what each gives on its own
    no_depth = View(query.rgb, np.zeros_like(query.depth), query.K)
    joint_a, joint_q = refine_pair((prob_a, prob_q), (views[0], no_depth), 0.5)
    assert np.array_equal(joint_q, prob_q > 0.5) and np.array_equal(joint_a, refine_mask(prob_a, views[0], 0.5))


def test_joint_refinement_follows_the_colour_words_of_the_prompt(scene):
    # the network is equally sure of the white mug and the (green glass) wine bottle beside it; the
    # colour word of the prompt decides
    from oryon.data.descriptions import colour_names

    mug, bottle = scene.masks_visib[0], scene.masks_visib[1]
    for word, target, other in (("white", mug, bottle), ("green", bottle, mug)):  # what their pixels are called
        assert np.mean(colour_names(scene.rgb[target]) == word) > 0.3 and np.mean(colour_names(scene.rgb[other]) == word) < 0.1
    prob = _blob_on(scene.masks_visib, [0.5, 0.5, 0.02])
    views = (_view(scene), _view(scene))
    for word, target, other in (("white", mug, bottle), ("green", bottle, mug)):
        mask, _ = refine_pair((prob, prob), views, 0.3, prompt=f"{word} object")
        assert mask_iou(mask, target) > 0.8 and mask_iou(mask, other) < 0.15, word
    # with prompt_colour_weight 0 the prompt does not matter
    off = MaskRefineConfig(prompt_colour_weight=0.0)
    masks = [refine_pair((prob, prob), views, 0.3, off, prompt=f"{w} object")[0] for w in ("white", "green")]
    assert np.array_equal(*masks)


def test_size_words_prefer_hypotheses_of_that_size():
    from oryon.mask_refine import size_word_fit, visible_diameter

    rng = np.random.default_rng(0)
    box = rng.uniform(0, 1, (2000, 3)) * [200.0, 60.0, 20.0]  # a 200 x 60 x 20 mm box, turned
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    assert abs(visible_diameter(box @ R.T + 500) - np.linalg.norm([200, 60, 20]) * 0.96) < 8  # 2nd-98th percentile
    assert size_word_fit("small", 100.0) == 1.0 and size_word_fit("small", 240.0) == 0.5
    assert size_word_fit("large", 400.0) == 1.0 and size_word_fit("large", 175.0) == 0.5
    assert size_word_fit(None, 5.0) == 1.0 and size_word_fit("large", 0.0) == 0.02


def test_joint_refinement_follows_the_size_word_of_the_prompt(scene):
    # the network is equally sure of the mug and the larger wine bottle beside it (colour and cover, the
    # share of probability mass, which favours the bottle, left out); "small" / "large" decide
    from oryon.mask_refine import visible_diameter

    mug, bottle = scene.masks_visib[0], scene.masks_visib[1]
    points = scene.depth > 0
    assert visible_diameter(_points(scene, mug & points)) < visible_diameter(_points(scene, bottle & points))
    prob = _blob_on(scene.masks_visib, [0.5, 0.5, 0.02])
    views = (_view(scene), _view(scene))
    no_colour = MaskRefineConfig(colour_weight=0.0, prompt_colour_weight=0.0, cover_weight=0.0)
    for word, target, other in (("small", mug, bottle), ("large", bottle, mug)):
        mask, _ = refine_pair((prob, prob), views, 0.3, no_colour, prompt=f"{word} object")
        assert mask_iou(mask, target) > 0.8 and mask_iou(mask, other) < 0.15, word
    off = MaskRefineConfig(colour_weight=0.0, prompt_colour_weight=0.0, cover_weight=0.0, prompt_size_weight=0.0)
    masks = [refine_pair((prob, prob), views, 0.3, off, prompt=f"{w} object")[0] for w in ("small", "large")]
    assert np.array_equal(*masks)


def test_shape_words_measure_height_along_the_table_normal():
    from oryon.mask_refine import shape_word_fit

    rng = np.random.default_rng(1)
    up = np.array([0.0, -0.6, -0.8])  # the table's normal, towards a camera looking down at it
    side = np.cross(up, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    frame = np.stack([np.cross(side, up), side, up], axis=1)  # columns: two table directions, then up
    bottle, comb = (rng.uniform(0, 1, (3000, 3)) * size @ frame.T + [0, 0, 600]
                    for size in ([70.0, 70.0, 300.0], [180.0, 40.0, 8.0]))
    assert shape_word_fit("tall", bottle, up) == 1.0 and shape_word_fit("flat", comb, up) == 1.0
    assert shape_word_fit("tall", comb, up) < 0.05 and shape_word_fit("flat", bottle, up) < 0.1
    assert shape_word_fit("tall", comb, None) == 1.0 and shape_word_fit(None, comb, up) == 1.0  # no plane, no word


def test_joint_refinement_follows_the_shape_word_of_the_prompt(scene):
    # mug and wine bottle equally likely (colour, cover and size left out): "tall" takes the bottle
    mug, bottle = scene.masks_visib[0], scene.masks_visib[1]
    prob = _blob_on(scene.masks_visib, [0.5, 0.5, 0.02])
    views = (_view(scene), _view(scene))
    words_only = MaskRefineConfig(colour_weight=0.0, prompt_colour_weight=0.0, cover_weight=0.0,
                                  prompt_size_weight=0.0, prompt_shape_weight=1.0)
    mask, _ = refine_pair((prob, prob), views, 0.3, words_only, prompt="tall object")
    assert mask_iou(mask, bottle) > 0.8 and mask_iou(mask, mug) < 0.15


def _points(scene, mask):
    from oryon.geometry import backproject
    return backproject(scene.depth, scene.K, mask)[0]


class GivenProbabilities(OryonPipeline):
    """The pipeline with the network's output replaced by fixed (anchor, query) probabilities."""

    def __init__(self, probs, cfg):
        self.cfg, self.probs = cfg, probs

    def _network(self, anchor, query, prompt):
        return {"prob_a": self.probs[0], "prob_q": self.probs[1], "feats_a": None, "feats_q": None}, 0.0


def _pose_check_case(catalog_models, scene, check: int):
    """Anchor and query views where the pair score alone (colour words, histograms and class grounding left out) prefers
    the mug in the anchor with the box in the query (the network is surer of the box there), and the
    pipeline checking the best `check` pairs by their pose -> (pipeline, views, query scene)."""
    query = _touching_scene(catalog_models, [4, 1], elevation_deg=30.0, azimuth_deg=60.0, seed=1)
    probs = (_blob_on(scene.masks_visib, [0.8, 0.1, 0.1]), _blob_on(query.masks_visib, [0.8, 0.5]))
    cfg = apply_overrides(PipelineConfig(), ["mask_refinement.colour_weight=0", "mask_refinement.prompt_colour_weight=0",
                                             "mask_refinement.prompt_class_weight=0", f"mask_refinement.pose_check={check}"])
    return GivenProbabilities(probs, cfg), (_view(scene), _view(query)), query


def test_pose_check_picks_the_hypotheses_that_agree_on_a_pose(catalog_models, scene, monkeypatch):
    # registration cannot put the mug onto the box, so the pose check takes the query's mug and its pose
    import itertools
    from types import SimpleNamespace

    import oryon.pipeline as pipeline_module
    from oryon.metrics.pose import adds, query_pose_from_relative

    # a clock that ticks once per reading: a stage's time counts its timed steps, whatever the machine's load
    ticks = itertools.count()
    monkeypatch.setattr(pipeline_module, "time", SimpleNamespace(perf_counter=lambda: float(next(ticks))))
    chosen = {}
    for check in (1, 4):
        pipe, views, query = _pose_check_case(catalog_models, scene, check)
        chosen[check] = pipe(*views, "object")
    assert mask_iou(chosen[1].mask_q, query.masks_visib[0]) > 0.6 and mask_iou(chosen[1].mask_q, query.masks_visib[1]) < 0.2
    best = chosen[4]
    assert mask_iou(best.mask_a, scene.masks_visib[0]) > 0.8 and mask_iou(best.mask_q, query.masks_visib[1]) > 0.8
    assert best.ok and best.confidence > chosen[1].confidence
    # ADD-S (the mug is nearly symmetric) within 10 % of its diameter, as in the BOP's ADD(S) recall
    mug = bop._load_mesh(str(bop.model_path(catalog_models, 1)))
    T_m2c = query_pose_from_relative(best.T_aq, scene.gts[0]["T_m2c"])
    assert adds(T_m2c, query.gts[1]["T_m2c"], mug.vertices) < 0.1 * bop.read_models_info(
        catalog_models / "models_info.json")[1]["diameter"]
    assert best.timings["registration"] > chosen[1].timings["registration"]  # every hypothesis tried counts
    # the pairs were compared by quick registrations; the pose reported is the full one of the chosen pair
    full = pipe(*views, "object", masks=(best.mask_a, best.mask_q))
    assert full.ok
    np.testing.assert_allclose(best.T_aq, full.T_aq, atol=1e-9)
    assert best.confidence == full.confidence


def test_pose_check_trials_are_quick_and_a_failed_full_registration_falls_back(catalog_models, scene, monkeypatch):
    import oryon.pipeline as pipeline_module
    from oryon.registration import RegistrationResult

    pipe, views, query = _pose_check_case(catalog_models, scene, 4)
    first_choice = pipe(*views, "object")
    real_register, refined = pipeline_module.register, []

    def first_full_registration_fails(P_a, P_q, cfg, **clouds):
        refined.append(cfg.icp)
        if cfg.icp and refined.count(True) == 1:
            return RegistrationResult.failure("made to fail", len(P_a))
        return real_register(P_a, P_q, cfg, **clouds)

    monkeypatch.setattr(pipeline_module, "register", first_full_registration_fails)
    fallback = pipe(*views, "object")
    assert refined[-2:] == [True, True] and not any(refined[:-2])  # quick trials (no ICP), then two full
    assert fallback.ok and fallback.reason is None
    assert not (np.array_equal(fallback.mask_a, first_choice.mask_a) and np.array_equal(fallback.mask_q, first_choice.mask_q))


def test_pose_check_finds_the_counterpart_the_network_misses(catalog_models):
    # the network finds the mug in the anchor but gives the query's mug no probability (a miss on the
    # plate beside it): the mug's counterparts in the query join the pose check, and the one that
    # agrees on a pose is the query's mug (the anchor holds no other white object that a counterpart of
    # the plate could be)
    scene = _touching_scene(catalog_models, [1, 3], elevation_deg=35.0, azimuth_deg=-90.0)
    query = _touching_scene(catalog_models, [2, 1], elevation_deg=45.0, azimuth_deg=60.0, seed=2)
    probs = (_blob_on(scene.masks_visib, [0.8, 0.02]), _blob_on(query.masks_visib, [0.5, 0.0]))
    views = (_view(scene), _view(query))
    chosen = {}
    for count in (0, 2):
        cfg = apply_overrides(PipelineConfig(), ["mask_refinement.prompt_class_weight=0", "mask_refinement.pose_check=4",
                                                 f"mask_refinement.counterpart_candidates={count}"])
        chosen[count] = GivenProbabilities(probs, cfg)(*views, "object")
    plate, mug = query.masks_visib
    assert mask_iou(chosen[0].mask_q, plate) > 0.8
    # the hypotheses: the ranked pairs, then at most 2 counterparts per view; no pair of masks is tried twice
    smoothed, cfg = GivenProbabilities(probs, PipelineConfig()).smoothed_views(*views), MaskRefineConfig()
    ranked = refine_pair_hypotheses(probs, smoothed, 0.5, cfg, top=4)
    extended = refine_pair_hypotheses(probs, smoothed, 0.5, cfg, top=4, counterparts=True)
    assert len(ranked) < len(extended) <= len(ranked) + 4
    assert all(np.array_equal(x[1], y[1]) and np.array_equal(x[2], y[2]) for x, y in zip(ranked, extended))
    pairs = {(a.tobytes(), q.tobytes()) for _, a, q in extended}
    assert len(pairs) == len(extended)
    assert any(mask_iou(q, mug) > 0.8 for _, _, q in extended[len(ranked):])
    best = chosen[2]
    assert mask_iou(best.mask_a, scene.masks_visib[0]) > 0.8 and mask_iou(best.mask_q, mug) > 0.8
    assert best.ok and best.confidence > chosen[0].confidence
    from oryon.metrics.pose import adds, query_pose_from_relative

    T_m2c = query_pose_from_relative(best.T_aq, scene.gts[0]["T_m2c"])
    mug_mesh = bop._load_mesh(str(bop.model_path(catalog_models, 1)))
    assert adds(T_m2c, query.gts[1]["T_m2c"], mug_mesh.vertices) < 0.1 * bop.read_models_info(
        catalog_models / "models_info.json")[1]["diameter"]
