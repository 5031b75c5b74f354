"""Golden outputs (open_clip style): a seeded tiny model and the demo pair, compared with the numbers
stored under tests/data. A change of any of them is a change of behaviour: when it is intended,
regenerate with ``ORYON_UPDATE_GOLDEN=1 pytest tests/test_golden.py`` and commit the new files."""
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from oryon.demo import load_example
from oryon.metrics import mask_iou
from oryon.model import create_model
from test_model import random_encoded, tiny_config

DATA = Path(__file__).resolve().parent / "data"
UPDATE = os.environ.get("ORYON_UPDATE_GOLDEN") == "1"


def _check_or_write(path: Path, values: dict, compare) -> None:
    if UPDATE:
        if path.suffix == ".npz":
            np.savez_compressed(path, **values)
        else:
            path.write_text(json.dumps(values, indent=1) + "\n")
        pytest.skip(f"wrote {path.name}")
    assert path.is_file(), f"{path} missing: run with ORYON_UPDATE_GOLDEN=1"
    stored = dict(np.load(path)) if path.suffix == ".npz" else json.loads(path.read_text())
    assert set(stored) == set(values)
    compare(stored, values)


def test_seeded_tiny_model_outputs():
    """Fusion + decoder of a tiny paper-kind config, initialised from seed 0, on seeded encoder outputs."""
    torch.manual_seed(0)
    cfg = tiny_config()
    model = create_model(cfg, load_encoders=False).eval()
    enc_a, enc_q = random_encoded(cfg, 1, seed=1), random_encoded(cfg, 1, seed=2)
    text = torch.randn(1, cfg.fusion.num_templates, cfg.fusion.text_dim, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        out = model.forward_features(enc_a, enc_q, text)
    values = {k: out[k][0, :4].float().numpy() for k in ("mask_logits_a", "mask_logits_q", "feats_a", "feats_q")}

    def compare(stored, got):
        for k in got:
            np.testing.assert_allclose(got[k], stored[k], rtol=1e-4, atol=1e-5, err_msg=k)

    _check_or_write(DATA / "golden_tiny_model.npz", values, compare)


@pytest.fixture(scope="module")
def demo_result():
    from oryon.pipeline import OryonPipeline

    anchor, query, info = load_example()
    return OryonPipeline.from_pretrained("lite")(anchor, query, info["prompt"]), info


def test_demo_pair_golden(demo_result):
    result, info = demo_result
    ious = [mask_iou(m, g) for m, g in zip((result.mask_a, result.mask_q), info["masks_gt"])]
    values = {"T_aq": result.T_aq.tolist(), "n_matches": len(result.matches), "n_inliers": int(result.inliers.sum()),
              "mask_pixels": [int(result.mask_a.sum()), int(result.mask_q.sum())], "mask_iou": ious,
              "confidence": float(result.confidence)}

    def compare(stored, got):
        T, T_ref = np.asarray(got["T_aq"]), np.asarray(stored["T_aq"])
        np.testing.assert_allclose(T[:3, :3], T_ref[:3, :3], atol=2e-3)
        np.testing.assert_allclose(T[:3, 3], T_ref[:3, 3], atol=0.5)  # mm
        assert got["n_matches"] == stored["n_matches"]
        assert abs(got["n_inliers"] - stored["n_inliers"]) <= 2
        np.testing.assert_allclose(got["mask_pixels"], stored["mask_pixels"], rtol=0.005)
        np.testing.assert_allclose(got["mask_iou"], stored["mask_iou"], atol=0.005)
        assert got["confidence"] == pytest.approx(stored["confidence"], abs=0.02)

    _check_or_write(DATA / "golden_demo_pair.json", values, compare)
