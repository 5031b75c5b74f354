"""Tabletop scenes, the synth job (determinism, resume) and pair sampling / GT correspondences."""
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import requires_catalogs
from oryon.data import synth
from oryon.data.bop import BopDataset
from oryon.data.pairs import (Pair, gt_correspondences, load_pairs, pairs_path, reprojection_error, sample_pairs,
                              save_pairs)
from oryon.data.scenes import (SynthConfig, _footprint, add_same_category, float_objects, kelvin_to_rgb,
                               place_objects, rectangles_overlap, sample_camera, scene_object_ids)
from oryon.errors import OryonInputError
from oryon.geometry import axis_angle_to_R, backproject, invert_T, make_T, relative_pose, transform_points

pytestmark = requires_catalogs
CFG = SynthConfig(width=160, height=120, views_per_scene=3, objects_per_scene=(3, 3), min_scenes=3,
                  pairs_per_scene=2, min_matches_train=20, min_px_visib=20, layout_radius_mm=200)


@pytest.fixture(scope="module")
def models(catalog_models):
    return catalog_models


@pytest.fixture(scope="module")
def dataset(models, tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    summary = synth.synthesize(out, "train", 6, seed=3, config=CFG, progress=False, models_from=models)
    return out, summary


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / "train").rglob("*")) if p.is_file()} | \
        {"pairs": (root / "pairs" / "train.json").read_bytes()}


def test_layout_has_no_interpenetration():
    rng = np.random.default_rng(0)
    sizes = [np.array([120.0, 80.0, 50.0]), np.array([90.0, 90.0, 200.0]), np.array([200.0, 30.0, 20.0])] * 2
    poses = place_objects(rng, sizes, SynthConfig())
    placed = [(s, T) for s, T in zip(sizes, poses) if T is not None]
    assert len(placed) >= 5
    fps = [_footprint(s[:2], np.arctan2(T[1, 0], T[0, 0]), T[:2, 3]) for s, T in placed]
    for i in range(len(fps)):
        for j in range(i + 1, len(fps)):
            assert not rectangles_overlap(fps[i], fps[j])
    for s, T in placed:  # resting on the table (z = 0), upright
        assert np.isclose(T[2, 3] - s[2] / 2, 0) and np.isclose(T[2, 2], 1)
        assert np.linalg.norm(T[:2, 3]) <= SynthConfig().layout_radius_mm + 1e-9


def test_cameras_and_lights_within_ranges():
    cfg = SynthConfig()
    rng = np.random.default_rng(1)
    target = np.array([10.0, -20.0, 30.0])
    for k in range(20):
        T_c2w = invert_T(sample_camera(rng, target, cfg, azimuth=k))
        eye, forward = T_c2w[:3, 3], T_c2w[:3, 2]
        d = np.linalg.norm(eye - target)
        assert cfg.cam_distance_mm[0] <= d <= cfg.cam_distance_mm[1]
        el = np.degrees(np.arcsin((eye - target)[2] / d))
        assert cfg.cam_elevation_deg[0] - 1e-6 <= el <= cfg.cam_elevation_deg[1] + 1e-6
        assert np.allclose(forward, (target - eye) / d)  # looks at the target
        far = invert_T(sample_camera(rng, target, cfg, azimuth=k, min_distance_mm=900.0))[:3, 3]
        assert 900.0 <= np.linalg.norm(far - target) <= cfg.cam_distance_mm[1]
    warm, cold = kelvin_to_rgb(2700), kelvin_to_rgb(9000)
    assert warm[0] > warm[2] and cold[2] > cold[0] and np.allclose(kelvin_to_rgb(6600), 1, atol=0.05)


def test_scene_objects_cover_all_objects_deterministically():
    ids = list(range(1, 21))
    cfg = SynthConfig()
    scenes = [scene_object_ids(ids, s, 5, cfg) for s in range(12)]
    assert scenes == [scene_object_ids(ids, s, 5, cfg) for s in range(12)]
    assert all(cfg.objects_per_scene[0] - 1 <= len(s) <= cfg.objects_per_scene[1] for s in scenes)
    counts = np.bincount([o for s in scenes for o in s], minlength=21)[1:]
    assert counts.min() >= 2  # every object in at least two scenes, as pairs need
    assert scenes[3] != scene_object_ids(ids, 3, 6, cfg)


def test_same_category_distractors_and_floating_objects():
    categories = {1: "cup", 2: "cup", 3: "cup", 4: "bottle", 5: "bottle", 6: "plate", 7: None}
    rng = np.random.default_rng(0)
    for _ in range(20):
        out = add_same_category([1, 6, 7], list(categories), categories, rng)
        assert out[:3] == [1, 6, 7] and len(out) == 4 and categories[out[3]] == "cup"  # plates and None have no sibling
    assert len(add_same_category([1, 4, 6], list(categories), categories, rng, count=2)) == 5
    assert add_same_category([1, 2, 3], list(categories), categories, rng) == [1, 2, 3]  # no cup left

    diameters = [150.0, 200.0, 90.0, 120.0]
    poses = float_objects(np.random.default_rng(1), diameters, SynthConfig())
    kept = [(d, T) for d, T in zip(diameters, poses) if T is not None]
    assert len(kept) == 4
    for a in range(4):
        (d, T) = kept[a]
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(T[:3, :3]), 1)
        for e, U in kept[a + 1:]:
            assert np.linalg.norm(T[:3, 3] - U[:3, 3]) > (d + e) / 2  # bounding spheres apart
    assert min(abs(T[2, 2]) for _, T in kept) < 0.99  # not all upright


def test_synth_ingredients_leave_default_datasets_alone(dataset, models, tmp_path):
    # settings added later are out of the fingerprint at their defaults: existing datasets stay valid
    out, _ = dataset
    fp = synth._fingerprint("train", 3, CFG, synth.AssetConfig(), models)
    assert "same_category_prob" not in fp["config"] and fp == synth.read_json(out / "synth-train.json")
    mixed = SynthConfig(**{**CFG.__dict__, "same_category_prob": 1.0, "floating_share": 1.0})
    summary = synth.synthesize(tmp_path, "train", 4, seed=3, config=mixed, progress=False, models_from=models)
    ds = BopDataset(tmp_path, "train")
    metas = [synth.read_json(tmp_path / "train" / f"{s:06d}" / "scene_meta.json") for s in ds.scene_ids()]
    assert summary["pairs"] == 4 and all(m["table"] == "backdrop" for m in metas)
    up = [(invert_T(ds.camera(s, 0)["T_w2c"]) @ ann["T_m2c"])[2, 2] for s in ds.scene_ids() for ann in ds.gt(s, 0)]
    assert min(up) < 0.9  # objects in any orientation, not upright on a table


def test_synth_writes_bop_and_pairs(dataset):
    out, summary = dataset
    ds = BopDataset(out, "train")
    assert summary["pairs"] == 6 and summary["scenes"] == len(ds.scene_ids()) >= 3
    assert not list((out / "train").glob(".tmp-*"))
    for s in ds.scene_ids():
        assert ds.image_ids(s) == [0, 1, 2]
        v = ds.view(s, 0)
        assert v.rgb.shape == (120, 160, 3) and v.depth.shape == (120, 160) and v.depth.max() > 0
        for g, info in enumerate(ds.gt_info(s, 0)):
            m, mv = ds.mask(s, 0, g), ds.mask_visib(s, 0, g)
            assert not (mv & ~m).any()
            assert info["px_count_visib"] == mv.sum() and info["px_count_all"] == m.sum()
    pairs = load_pairs(pairs_path(out, "train"))
    assert len(pairs) == 6
    for p in pairs:
        assert p.scene_a != p.scene_q  # pairs come from different scenes
        T_a = ds.gt(p.scene_a, p.im_a)[p.gt_idx_a]["T_m2c"]
        T_q = ds.gt(p.scene_q, p.im_q)[p.gt_idx_q]["T_m2c"]
        assert ds.gt(p.scene_a, p.im_a)[p.gt_idx_a]["obj_id"] == p.obj_id == ds.gt(p.scene_q, p.im_q)[p.gt_idx_q]["obj_id"]
        assert np.allclose(p.T_aq, T_q @ np.linalg.inv(T_a), atol=1e-6)
        assert p.prompt == ds.objects[p.obj_id]["description"]
        assert p.n_matches >= CFG.min_matches_train
        for s, i, g in ((p.scene_a, p.im_a, p.gt_idx_a), (p.scene_q, p.im_q, p.gt_idx_q)):
            x, y, w, h = ds.gt_info(s, i)[g]["bbox_obj"]  # whole objects only: not cut by the border
            assert x > 0 and y > 0 and x + w < CFG.width and y + h < CFG.height


def test_depth_lies_on_model_surface(dataset):
    out, _ = dataset
    ds = BopDataset(out, "train")
    checked = 0
    for s in ds.scene_ids():
        for im in ds.image_ids(s):
            depth, K = ds.depth(s, im), ds.camera(s, im)["cam_K"]
            for g, ann in enumerate(ds.gt(s, im)):
                mask = ds.mask_visib(s, im, g)
                if mask.sum() < 30:
                    continue
                pts = transform_points(invert_T(ann["T_m2c"]), backproject(depth, K, mask)[0])
                mesh = ds.model(ann["obj_id"])
                surface = np.concatenate([mesh.vertices, mesh.sample(30000, seed=0)])
                assert np.median(cKDTree(surface).query(pts)[0]) < 1.5
                checked += 1
    assert checked >= 5


def test_gt_correspondences_reproject(dataset):
    out, _ = dataset
    ds = BopDataset(out, "train")
    for p in load_pairs(pairs_path(out, "train")):
        uv_a, uv_q = gt_correspondences(ds, p)
        assert len(uv_a) == p.n_matches and uv_a.dtype.kind == "i"
        err = reprojection_error(ds, p, uv_a, uv_q)
        assert np.median(err) <= 1.0 and np.percentile(err, 95) <= 1.5
        # a wrong relative pose finds (almost) no matches
        shifted = p.T_aq.copy()
        shifted[:3, 3] += 40.0
        wrong = Pair(**{**p.__dict__, "T_aq": shifted})
        assert len(gt_correspondences(ds, wrong)[0]) < 0.1 * max(len(uv_a), 1)


def test_pairs_io_and_real_dataset_prompts(dataset, tmp_path):
    out, _ = dataset
    ds = BopDataset(out, "train")
    ds.objects = {}  # like a real BOP dataset without objects.json
    pairs = sample_pairs(ds, 3, seed=1, min_matches=0, min_px_visib=20, prompts={})
    assert all(p.prompt == f"object {p.obj_id}" for p in pairs)
    mapped = sample_pairs(ds, 3, seed=1, min_matches=0, min_px_visib=20, prompts={o: "thing" for o in range(99)})
    assert [p.prompt for p in mapped] == ["thing"] * 3
    assert [(p.scene_a, p.im_a, p.scene_q, p.im_q) for p in pairs] == [(p.scene_a, p.im_a, p.scene_q, p.im_q) for p in mapped]
    save_pairs(tmp_path / "p.json", pairs)
    back = load_pairs(tmp_path / "p.json")
    assert [b.__dict__.keys() for b in back] == [p.__dict__.keys() for p in pairs]
    assert all(np.array_equal(a.T_aq, b.T_aq) and a.prompt == b.prompt for a, b in zip(pairs, back))
    (tmp_path / "bad.json").write_text('{"pairs": [{"pair_id": 0}]}')
    with pytest.raises(OryonInputError):
        load_pairs(tmp_path / "bad.json")


def test_relative_pose_convention():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(10, 3)) * 50
    T_a = make_T(axis_angle_to_R([0, 1, 0], 0.3), [10, 20, 600])
    T_q = make_T(axis_angle_to_R([1, 0, 0], -0.5), [-30, 5, 800])
    assert np.allclose(transform_points(relative_pose(T_a, T_q), transform_points(T_a, pts)), transform_points(T_q, pts))


def test_deterministic_and_resumable(dataset, models, tmp_path, monkeypatch):
    out, _ = dataset
    reference = _files(out)
    # an interrupted run: the second scene fails half-way through writing
    calls = {"n": 0}
    original = synth.write_scene

    def crash(path, views, meta, rgb_ext="png"):
        calls["n"] += 1
        if calls["n"] == 2:
            original(path, views[:1], meta, rgb_ext)
            raise KeyboardInterrupt
        original(path, views, meta, rgb_ext)

    monkeypatch.setattr(synth, "write_scene", crash)
    with pytest.raises(KeyboardInterrupt):
        synth.synthesize(tmp_path, "train", 6, seed=3, config=CFG, progress=False, models_from=models)
    monkeypatch.setattr(synth, "write_scene", original)
    assert len(BopDataset(tmp_path, "train").scene_ids()) == 1  # the half-written scene is not visible
    assert list((tmp_path / "train").glob(".tmp-*"))
    synth.synthesize(tmp_path, "train", 6, seed=3, config=CFG, progress=False, models_from=models)
    assert not list((tmp_path / "train").glob(".tmp-*"))
    assert _files(tmp_path) == reference  # byte-identical to the uninterrupted run with the same seed
    other = tmp_path / "other"
    synth.synthesize(other, "train", 6, seed=4, config=CFG, progress=False, models_from=models)
    assert _files(other) != reference


def test_preview_and_stats(dataset, tmp_path):
    out, _ = dataset
    from PIL import Image

    from oryon.visualization import dataset_preview

    png = dataset_preview(out, "train", tmp_path / "sheet.png", n=2)
    im = np.asarray(Image.open(png))
    assert im.shape[0] > 100 and im.std() > 10
    rgb = im[..., :3].astype(int)
    assert (rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2]) > 60).sum() > 100  # the masks, tinted green
    st = synth.stats(out, "train", measure_fps=False)
    assert st["objects"] <= 4 and st["images"] == 3 * st["scenes"] and 0 < st["visib_fract_mean"] <= 1
    assert st["pairs"]["pairs"] == 6
    with pytest.raises(OryonInputError):
        synth.synthesize(tmp_path, "banana", 5)  # val became a split: test an unknown one


def test_depth_noise_is_sensor_like():
    from oryon.data.scenes import add_depth_noise

    depth = np.full((120, 160), 1000.0, np.float32)
    depth[:, 80:] = 500.0
    noisy = add_depth_noise(np.random.default_rng(0), depth, SynthConfig(depth_noise_std_mm=2.0))
    valid = noisy > 0
    far, near = (noisy - depth)[valid & (depth == 1000)], (noisy - depth)[valid & (depth == 500)]
    assert abs(far.std() - 2.0) < 0.2 and abs(near.std() - 0.5) < 0.1  # grows with z^2
    assert 0.005 < 1 - valid.mean() < 0.05
    assert (~valid[:, 78:82]).mean() > 5 * (1 - valid[:, :60]).mean()  # holes along the depth edge
