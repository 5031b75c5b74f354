"""Class grounding (`oryon.model.grounding`): an ImageNet classifier's view of each hypothesis, weighed
by the prompt's similarity to the class names, on a rendered scene (mug, wine bottle, medicine box)."""
import numpy as np
import pytest
import torch

from conftest import requires_catalogs
from oryon.mask_refine import MaskRefineConfig, refine_pair
from oryon.metrics import mask_iou
from oryon.model.encoders import MiniLMTextEncoder
from oryon.model.grounding import (CLASS_EMBEDDINGS_FILE, CLASS_TEMPLATE, ClassGrounding, hypothesis_crop,
                                   imagenet_class_names)
from test_masks import _blob_on, _touching_scene, _view


@pytest.fixture(scope="module")
def text():
    return MiniLMTextEncoder(num_templates=1)


@pytest.fixture(scope="module")
def grounding(text):
    return ClassGrounding(text.encode_sentences)


@pytest.fixture(scope="module")
def scene(catalog_models):
    return _touching_scene(catalog_models, [1, 3, 4], elevation_deg=35.0, azimuth_deg=-90.0)


def test_shipped_class_embeddings_are_minilm_embeddings_of_the_class_names(text):
    from safetensors.torch import load_file

    names = imagenet_class_names()
    assert len(names) == 1000 and names[504] == "coffee mug" and names[907] == "wine bottle"
    shipped = load_file(str(CLASS_EMBEDDINGS_FILE))["embeddings"].float()
    rows = [0, 504, 907, 999]
    fresh = text.encode_sentences([CLASS_TEMPLATE.format(names[k]) for k in rows])
    torch.testing.assert_close(shipped[rows], fresh, atol=2e-3, rtol=0)


def test_crop_is_square_around_the_mask_and_grey_outside():
    rgb = np.zeros((100, 200, 3), np.uint8)
    rgb[40:60, 50:90] = 255  # a 20 x 40 white box
    mask = rgb[..., 0] > 0
    crop = hypothesis_crop(rgb, mask[::2, ::2], size=64, margin=0.0)  # a mask at half resolution
    assert crop.shape == (64, 64, 3)
    grounding_of_nothing = hypothesis_crop(rgb, np.zeros_like(mask), size=64)
    assert np.all(grounding_of_nothing == 128)
    assert (crop[:, :, 0] > 200).mean() == pytest.approx(0.5, abs=0.05)  # 40 wide over 64 px: half the rows
    assert np.all(crop[:8] == 128) and np.all(crop[-8:] == 128)  # above and below: outside the mask


def test_nested_hypotheses_share_their_best_class_score():
    from oryon.mask_refine import _relative_class_scores

    whole = np.zeros((10, 10), bool)
    whole[2:8, 2:8] = True
    part, other = np.zeros_like(whole), np.zeros_like(whole)
    part[2:5, 2:8], other[0:2, 0:2] = True, True
    given = {whole.tobytes(): 0.2, part.tobytes(): 0.8, other.tobytes(): 0.4}
    calls = []

    def scores(side, masks):
        calls.append(len(masks))
        return np.array([given[m.tobytes()] for m in masks])

    masks = [whole, part, other, part]  # a repeated mask is classified once
    np.testing.assert_allclose(_relative_class_scores(scores, 0, masks, share=True), [1.0, 1.0, 0.5, 1.0])
    np.testing.assert_allclose(_relative_class_scores(scores, 0, masks, share=False), [0.25, 1.0, 0.5, 1.0])
    assert calls == [3, 3]


@requires_catalogs
def test_grounding_scores_the_object_the_prompt_names(grounding, scene):
    mug, bottle = scene.masks_visib[0], scene.masks_visib[1]
    for prompt, target, other in (("white mug", mug, bottle), ("wine bottle", bottle, mug)):
        k_target, k_other, k_empty = grounding(scene.rgb, [target, other, np.zeros_like(target)], prompt)
        assert k_target > 2 * k_other and k_empty == 0, prompt


@requires_catalogs
def test_joint_refinement_follows_class_grounding(grounding, scene):
    # the network is equally sure of the mug and the bottle, colour and size cues left out: the classifier
    # decides; and with class candidates it finds an object the network hardly sees
    mug, bottle = scene.masks_visib[0], scene.masks_visib[1]
    views = (_view(scene), _view(scene))
    cfg = MaskRefineConfig(colour_weight=0.0, prompt_colour_weight=0.0, cover_weight=0.0, prompt_size_weight=0.0,
                           prompt_shape_weight=0.0, prompt_class_weight=1.0)
    for prompt, target, other in (("a mug", mug, bottle), ("a wine bottle", bottle, mug)):
        scores = lambda side, masks: grounding(views[side].rgb, masks, prompt)  # noqa: E731
        mask, _ = refine_pair((_blob_on(scene.masks_visib, [0.5, 0.5, 0.02]),) * 2, views, 0.3, cfg, prompt,
                              class_scores=scores)
        assert mask_iou(mask, target) > 0.8 and mask_iou(mask, other) < 0.15, prompt
    prob = _blob_on(scene.masks_visib, [0.5, 0.02, 0.02])  # the bottle is no candidate of the network's
    scores = lambda side, masks: grounding(views[side].rgb, masks, "a wine bottle")  # noqa: E731
    strong = MaskRefineConfig(**{**cfg.__dict__, "prompt_class_weight": 4.0})
    assert mask_iou(refine_pair((prob, prob), views, 0.3, strong, "a wine bottle", class_scores=scores)[0], mug) > 0.8
    found = MaskRefineConfig(**{**strong.__dict__, "class_candidates": 3})
    mask, _ = refine_pair((prob, prob), views, 0.3, found, "a wine bottle", class_scores=scores)
    assert mask_iou(mask, bottle) > 0.8
