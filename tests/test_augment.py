"""Training augmentation: recolouring a target with its prompt, photometric jitter, encoded copies, crops."""
import numpy as np
import pytest
import torch

from oryon.data.augment import (REFERENCE_RGB, ColourAugmentConfig, draw_recolouring, photometric_jitter,
                                recolour_prompt, recolour_word, rotate_hue)
from oryon.data.bop import BopDataset
from oryon.data.descriptions import colour_name, dominant_colours
from oryon.data.pairs import load_pairs, pairs_path
from oryon.training.data import PairFeatureDataset, augmented_copies, visible_objects
from oryon.training.module import AugmentConfig, crop_around_target, crop_view
from test_model import random_encoded, tiny_config
from test_training import synthetic_batch
from tiny_data import make_dataset, make_models

NO_JITTER = ColourAugmentConfig(recolour_prob=1.0, brightness=0.0, contrast=0.0, saturation=0.0, hue_deg=0.0)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("augment")
    return make_dataset(root, make_models(root))


def test_colour_words_follow_the_pixels():
    # a word becomes what most of its pixels are called after the rotation
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 256, (3000, 3)).astype(np.uint8)
    words = np.array([colour_name(p) for p in pixels])
    for degrees in (60, 120, 180, 240, 300):
        after = np.array([colour_name(p) for p in rotate_hue(pixels[:, None], degrees)[:, 0]])
        for word in ("red", "yellow", "green", "blue", "purple", "white"):
            names, counts = np.unique(after[words == word], return_counts=True)
            assert recolour_prompt(f"small {word} box", degrees, pixels[words == word]) == \
                f"small {names[np.argmax(counts)]} box"
    for word in ("white", "grey", "black"):  # no hue, no change
        assert {recolour_word(word, d) for d in range(0, 360, 30)} == {word}
    assert all(recolour_word(w, 0) == w for w in REFERENCE_RGB)


def test_recolour_prompt_rewrites_only_colour_words_and_consistently():
    assert recolour_prompt("small red and white patterned mug", 120) == "small green and white patterned mug"
    assert recolour_prompt("Blue can", 120) == "red can"
    assert recolour_prompt("red and orange box", 120) == "green box"  # both become green: said once
    assert recolour_prompt("large white teapot", 200) == "large white teapot"
    rng = np.random.default_rng(0)
    assert draw_recolouring("large white teapot", NO_JITTER, rng) is None  # nothing to rewrite
    degrees = draw_recolouring("small red box", NO_JITTER, rng)
    assert degrees is not None and recolour_prompt("small red box", degrees) != "small red box"
    assert draw_recolouring("small red box", ColourAugmentConfig(recolour_prob=0.0), rng) is None


def test_photometric_jitter_changes_the_image_not_its_size():
    rgb = np.random.default_rng(1).integers(0, 256, (40, 50, 3)).astype(np.uint8)
    out = photometric_jitter(rgb, ColourAugmentConfig(), np.random.default_rng(2))
    assert out.shape == rgb.shape and out.dtype == np.uint8 and not np.array_equal(out, rgb)
    still = ColourAugmentConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue_deg=0.0)
    assert np.abs(photometric_jitter(rgb, still, np.random.default_rng(2)).astype(int) - rgb).max() <= 1


def test_augmented_copy_recolours_the_target_in_both_views_and_its_prompt(dataset):
    ds = BopDataset(dataset, "train")
    pair = load_pairs(pairs_path(dataset, "train"))[0]
    aug = AugmentConfig(copies=2, colour=NO_JITTER)
    copies = augmented_copies(ds, pair, aug, seed=0)
    assert len(copies) == 2 and len({c["key_a"] for c in copies}) == 2
    again = augmented_copies(ds, pair, aug, seed=0)  # deterministic: the same keys and prompts
    assert [(c["key_a"], c["key_q"], c["prompt"]) for c in copies] == [(c["key_a"], c["key_q"], c["prompt"]) for c in again]
    assert augmented_copies(ds, pair, AugmentConfig(copies=0), seed=0) == []
    copy = copies[0]
    assert copy["prompt"] != pair.prompt
    new_words = set(copy["prompt"].split()) - set(pair.prompt.split())
    for view, (scene, im, gt) in (("a", (pair.scene_a, pair.im_a, pair.gt_idx_a)),
                                  ("q", (pair.scene_q, pair.im_q, pair.gt_idx_q))):
        before, after = ds.rgb(scene, im), copy[f"load_{view}"]()
        target = ds.mask_visib(scene, im, gt)
        assert np.array_equal(after[~target], before[~target])  # the rest of the image is untouched
        assert set(dominant_colours(after[target])) & new_words  # the pixels carry the prompt's new colour


class _Encodings:
    """A feature cache holding a distinct random encoding per image key and text per prompt."""

    def __init__(self, cfg):
        self.cfg, self.images, self.texts = cfg, {}, {}

    def get_image(self, key):
        return self.images.setdefault(key, random_encoded(self.cfg, 1, len(self.images)).to_dict())

    def get_text(self, prompt):
        return self.texts.setdefault(prompt, torch.randn(self.cfg.fusion.num_templates, self.cfg.fusion.text_dim))


def test_prompt_switch_names_another_object_of_the_view_with_its_own_mask(dataset):
    ds = BopDataset(dataset, "train")
    pair = load_pairs(pairs_path(dataset, "train"))[0]
    cfg = tiny_config()
    s = cfg.output_size
    seen = visible_objects(ds, pair.scene_a, pair.im_a, s, min_px_visib=20)
    assert pair.gt_idx_a in [o["gt_idx"] for o in seen] and len(seen) == 2  # the box and the can
    other = next(o for o in seen if o["gt_idx"] != pair.gt_idx_a)
    other_id = ds.gt(pair.scene_a, pair.im_a)[other["gt_idx"]]["obj_id"]
    assert other_id != pair.obj_id and other["prompts"][0] == ds.objects[other_id]["description"]
    target = torch.zeros(1, s, s)
    record = {"pair": pair, "copies": [{"key_a": "A", "key_q": "Q", "prompts": [pair.prompt]}],
              "mask_a": target, "mask_q": target, "uv_a": np.zeros((3, 2), np.float32),
              "uv_q": np.zeros((3, 2), np.float32), "others_a": [other], "others_q": []}
    cache = _Encodings(cfg)
    no_change = dict(hflip_prob=0.0, vflip_prob=0.0, copies=0, crop_tokens=0)
    samples = PairFeatureDataset([record] * 40, cache, num_matches=16, augment=AugmentConfig(switch_prob=1.0, **no_change))
    switched = 0
    for sample in samples:
        if torch.equal(sample["text"], cache.get_text(other["prompts"][0])):
            switched += 1  # view A with itself, the other object's mask, its cells matching themselves
            assert torch.equal(sample["enc_a"]["visual"], cache.get_image("A")["visual"])
            assert torch.equal(sample["enc_q"]["visual"], sample["enc_a"]["visual"])
            assert torch.equal(sample["mask_a"], other["mask"].float()) and torch.equal(sample["mask_q"], sample["mask_a"])
            uv = sample["match_a"][sample["match_valid"]].long()
            assert len(uv) == min(16, int(other["mask"].sum()))
            assert other["mask"][0, uv[:, 1], uv[:, 0]].all() and torch.equal(sample["match_q"], sample["match_a"])
        else:  # view Q has no other object: the pair's own sample
            assert torch.equal(sample["text"], cache.get_text(pair.prompt)) and sample["mask_a"] is target
    assert 10 < switched < 30  # either view, about half each
    plain = PairFeatureDataset([record] * 10, cache, num_matches=16, augment=AugmentConfig(**no_change))
    assert all(torch.equal(x["text"], cache.get_text(pair.prompt)) for x in plain)


def test_crop_keeps_matches_on_their_features_and_drops_the_rest():
    cfg = tiny_config()  # 4 x 4 coarse grid, 32 x 32 output
    sample = {k: (v[0] if torch.is_tensor(v) else {n: t[0] for n, t in v.items()})
              for k, v in synthetic_batch(cfg, 1, m=64).items()}
    s = cfg.output_size
    marks = torch.zeros(1, s, s)
    uv = sample["match_q"].long()
    marks[0, uv[:, 1], uv[:, 0]] = 1
    sample["mask_q"] = marks
    out = crop_view(sample, "q", top=1, left=2, size=2)
    assert out["enc_q"]["visual"].shape[-2:] == (2, 2) and out["enc_q"]["guidance.2"].shape[-2:] == (8, 8)
    assert out["mask_q"].shape[-2:] == (16, 16)
    kept = out["match_valid"]
    assert 0 < kept.sum() < sample["match_valid"].sum()
    uv2 = out["match_q"][kept].round().long()
    assert (out["mask_q"][0, uv2[:, 1], uv2[:, 0]] == 1).all()  # the same cells as before the crop
    assert torch.equal(out["enc_q"]["visual"], sample["enc_q"]["visual"][:, 1:3, 2:4])
    # around the target: the crop holds the mask's centre
    blob = torch.zeros(1, s, s)
    blob[0, 20:28, 2:8] = 1
    sample["mask_a"] = blob
    corners = set()
    for seed in range(20):
        cropped = crop_around_target(sample, 2, 1.0, torch.Generator().manual_seed(seed))
        assert cropped["mask_a"].sum() > 0 and cropped["enc_a"]["visual"].shape[-1] == 2
        corners.add(tuple(torch.nonzero(cropped["mask_a"][0]).min(0).values.tolist()))
    assert len(corners) > 1  # the target is not always at the same place in the crop
    anywhere = [crop_around_target(sample, 2, 0.0, torch.Generator().manual_seed(seed))["mask_a"].sum() > 0
                for seed in range(20)]
    assert 0 < sum(anywhere) < 20  # without the target rule, some crops miss it


def test_cropped_batches_train():
    from oryon.model import create_model
    from oryon.training.module import OryonLitModule

    cfg = tiny_config()
    module = OryonLitModule(create_model(cfg, load_encoders=False))
    batch = synthetic_batch(cfg, 2)
    samples = [crop_around_target({k: (v[i] if torch.is_tensor(v) else {n: t[i] for n, t in v.items()})
                                   for k, v in batch.items()}, 2) for i in range(2)]
    cropped = torch.utils.data.default_collate(samples)
    losses = module.criterion(module(cropped), cropped)
    assert cropped["mask_a"].shape[-1] == cfg.output_size // 2
    assert torch.isfinite(losses["loss"]) and losses["loss"] > 0
