"""Lightning module, augmentations and the encoder-feature cache on tiny synthetic data."""

import lightning as L
import numpy as np
import pytest
import torch

from oryon.errors import OryonInputError
from oryon.model import EncodedImage, create_model, load_checkpoint
from oryon.training.cache import FeatureCache
from oryon.training.module import OptimConfig, OryonLitModule, augment_sample, flip_view
from test_model import random_encoded, tiny_config, tiny_weights  # noqa: F401 (fixture)

torch.set_num_threads(2)


def synthetic_batch(cfg, b: int = 2, m: int = 32, seed: int = 0) -> dict:
    """Cached-feature batch: a square object, matches on it (same grid cells in A and Q)."""
    g = torch.Generator().manual_seed(seed)
    s = cfg.output_size
    mask = torch.zeros(b, 1, s, s)
    mask[..., s // 4 : 3 * s // 4, s // 4 : 3 * s // 4] = 1
    uv = torch.randint(s // 4, 3 * s // 4, (b, m, 2), generator=g).float()
    valid = torch.ones(b, m, dtype=torch.bool)
    valid[:, -4:] = False
    return {
        "enc_a": random_encoded(cfg, b, seed).to_dict(), "enc_q": random_encoded(cfg, b, seed + 1).to_dict(),
        "text": torch.randn(b, cfg.fusion.num_templates, cfg.fusion.text_dim, generator=g),
        "mask_a": mask, "mask_q": mask.clone(), "match_a": uv, "match_q": uv.clone(), "match_valid": valid,
    }


def test_few_steps_reduce_loss():
    torch.manual_seed(0)
    cfg = tiny_config()
    module = OryonLitModule(create_model(cfg, load_encoders=False))
    batch = synthetic_batch(cfg)
    opt = torch.optim.Adam(module.model.trainable_parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        loss = module.criterion(module(batch), batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0], losses


def test_flip_keeps_matches_on_the_same_features():
    cfg = tiny_config()
    sample = {k: (v[0] if torch.is_tensor(v) else {n: t[0] for n, t in v.items()}) for k, v in synthetic_batch(cfg, 1).items()}
    # mark the matched cells of Q's mask so we can check that they travel with the coordinates
    s = cfg.output_size
    mask = torch.zeros(1, s, s)
    uv = sample["match_q"].long()
    mask[0, uv[:, 1], uv[:, 0]] = 1
    sample["mask_q"] = mask
    out = flip_view(sample, "q", horizontal=True, vertical=True)
    uv2 = out["match_q"].long()
    assert (out["mask_q"][0, uv2[:, 1], uv2[:, 0]] == 1).all()
    assert torch.equal(out["enc_q"]["guidance.2"], sample["enc_q"]["guidance.2"].flip([-1, -2]))
    assert torch.equal(out["match_a"], sample["match_a"])  # A untouched
    # a coarse map cell and the output cells it covers stay together: left column -> right column
    assert torch.equal(out["enc_q"]["visual"][:, :, -1], sample["enc_q"]["visual"][:, :, 0].flip(-1))
    # augment_sample flips each view with its own coin: over a few seeds both views get flipped
    flipped = set()
    for seed in range(8):
        aug = augment_sample(sample, generator=torch.Generator().manual_seed(seed))
        flipped |= {v for v in "aq" if not torch.equal(aug[f"enc_{v}"]["visual"], sample[f"enc_{v}"]["visual"])}
    assert flipped == {"a", "q"}


def test_lightning_fit_resume_and_export(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config()
    batches = [synthetic_batch(cfg, 2, seed=i) for i in range(3)]
    loader = torch.utils.data.DataLoader(batches, batch_size=None)
    kw = dict(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False, log_every_n_steps=1)
    module = OryonLitModule(create_model(cfg, load_encoders=False), optim=OptimConfig(lr=1e-3))
    trainer = L.Trainer(max_epochs=1, default_root_dir=tmp_path, precision="bf16-mixed", **kw)
    trainer.fit(module, loader)
    ckpt = tmp_path / "last.ckpt"
    trainer.save_checkpoint(ckpt)
    assert trainer.callback_metrics["train_loss"] > 0
    sched = trainer.lr_scheduler_configs[0].scheduler
    assert sched.T_max == 3 and abs(sched.get_last_lr()[0] - 1e-5) < 1e-9  # cosine down to min_lr

    resumed = OryonLitModule(create_model(cfg, load_encoders=False), optim=OptimConfig(lr=1e-3))
    trainer2 = L.Trainer(max_epochs=2, default_root_dir=tmp_path, **kw)
    trainer2.fit(resumed, loader, ckpt_path=ckpt)
    assert trainer2.global_step == 6

    resumed.export(tmp_path / "oryon.safetensors")
    model = load_checkpoint(tmp_path / "oryon.safetensors", load_encoders=False)
    for k, v in resumed.model.trainable_state_dict().items():
        assert torch.equal(v, model.trainable_state_dict()[k])


def test_cache_roundtrip_resume_and_fingerprint(tmp_path, tiny_weights):
    cfg = tiny_config()
    _, _, weights = tiny_weights
    model = create_model(cfg, encoder_weights=weights).eval()
    cache = FeatureCache(tmp_path / "cache", cfg.encoder, weights="tiny")
    rng = np.random.default_rng(0)
    images = {f"scene/{i:06d}": rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for i in range(3)}
    calls = []

    def loader(k):
        def load():
            calls.append(k)
            return images[k]
        return load

    assert cache.fill_images(model.image_encoder, [(k, loader(k)) for k in list(images)[:2]], batch_size=2) == 2
    assert cache.fill_images(model.image_encoder, [(k, loader(k)) for k in images], batch_size=2) == 1
    assert calls == ["scene/000000", "scene/000001", "scene/000002"]  # cached images are not even loaded
    assert not list((tmp_path / "cache" / "images").glob("*.tmp"))

    got = cache.encoded(list(images))
    x = torch.stack([torch.from_numpy(images[k]).permute(2, 0, 1).float() / 255 for k in images])
    ref = model.encode_images(x)
    assert got.visual.dtype == torch.float32
    assert torch.allclose(got.visual, ref.visual, atol=2e-2 * ref.visual.abs().max())
    assert all(torch.allclose(a, b, atol=2e-2 * b.abs().max()) for a, b in zip(got.guidance, ref.guidance))

    assert cache.fill_texts(model.text_encoder, ["red mug", "drill", "red mug"]) == 2
    assert cache.get_text("drill").shape == (4, 24)
    with pytest.raises(OryonInputError):
        cache.get_image("missing")
    with pytest.raises(OryonInputError):
        FeatureCache(tmp_path / "cache", cfg.encoder, weights="other")

    # cached features train through the module like fresh ones
    batch = synthetic_batch(cfg, 1)
    batch["enc_a"] = EncodedImage(got.visual[:1], [g[:1] for g in got.guidance]).to_dict()
    batch["text"] = cache.get_text("drill")[None]
    losses = OryonLitModule(model).criterion(OryonLitModule(model)(batch), batch)
    assert torch.isfinite(losses["loss"])
