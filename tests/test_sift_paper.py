"""The authors' SIFT baseline (sift.mode=paper) beside our ratio-test SIFT."""
import cv2
import numpy as np
import pytest

from oryon.baselines.sift import SiftConfig, SiftMatcher
from oryon.config import apply_overrides
from oryon.errors import OryonInputError
from oryon.evaluation.runner import EvalConfig
from test_baselines import _errors, pair  # noqa: F401  (the textured affine pair fixture)


def test_paper_mode_follows_the_authors_recipe(pair):  # noqa: F811
    rgb_a, rgb_q, mask_a, mask_q, A = pair
    matcher = SiftMatcher(SiftConfig(mode="paper"))
    m = matcher(rgb_a, rgb_q, mask_a, mask_q)
    assert len(m) == 500                                   # exactly max_matches, drawn with replacement
    assert np.all(m.uv_a == np.floor(m.uv_a)) and np.all(m.uv_q == np.floor(m.uv_q))  # truncated keypoints
    ua, va = m.uv_a.astype(int).T
    uq, vq = m.uv_q.astype(int).T
    assert mask_a[va, ua].all() and mask_q[vq, uq].all()  # undilated mask, checked at the kept pixel
    assert np.all(m.scores > 0.75)                          # 1 - cosine distance, distance < 0.25
    # nearest neighbour by cosine without a ratio test: mostly right, but less clean than the ratio test
    assert np.mean(_errors(m, A) < 3.0) > 0.6
    ratio = SiftMatcher(SiftConfig(mode="ratio"))(rgb_a, rgb_q, mask_a, mask_q)
    assert np.mean(_errors(ratio, A) < 3.0) >= np.mean(_errors(m, A) < 3.0)
    # the same seed draws the same matches; the distance threshold is a real cut
    again = matcher(rgb_a, rgb_q, mask_a, mask_q)
    np.testing.assert_array_equal(again.uv_a, m.uv_a)
    strict = SiftMatcher(SiftConfig(mode="paper", cosine_threshold=0.02))(rgb_a, rgb_q, mask_a, mask_q)
    assert len(strict) == 500 and len(np.unique(strict.uv_a, axis=0)) < len(np.unique(m.uv_a, axis=0))


def test_mode_is_a_setting_of_the_evaluation():
    cfg = apply_overrides(EvalConfig(method="sift"), ["sift.mode=paper"])
    assert cfg.sift.mode == "paper" and cfg.table_row()["method"] == "SIFT (paper)"
    with pytest.raises(OryonInputError, match="sift.mode=.*choose one of ratio, paper"):
        apply_overrides(EvalConfig(method="sift"), ["sift.mode=lowe"])


def test_paper_mode_with_an_empty_mask_gives_no_matches(pair):  # noqa: F811
    rgb_a, rgb_q, _, mask_q, _ = pair
    m = SiftMatcher(SiftConfig(mode="paper"))(rgb_a, rgb_q, np.zeros(mask_q.shape, bool), mask_q)
    assert len(m) == 0
