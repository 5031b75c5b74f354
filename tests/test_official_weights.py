"""The authors' checkpoint: layout equivalence with their modules and the `oryon import-weights` converter.

tests/data/official/ holds, copied from the reference fixtures: the state-dict layout of the
authors' fusion + decoder (names, shapes) and the outputs their own modules gave on seeded weights
and inputs (the safetensors metadata says how both were drawn). The test redraws the same weights
in their layout, converts them with our importer, runs our modules and compares.
"""

import json
import zipfile
from pathlib import Path

import pytest
import torch
from safetensors import safe_open

from oryon.cli import main
from oryon.errors import OryonInputError
from oryon.model import EncoderWeights, create_model, read_checkpoint
from oryon.model.encoders import create_swin
from oryon.model.official import convert_official_state, official_to_oryon_key, oryon_to_official_key

torch.set_num_threads(2)
DATA = Path(__file__).parent / "data" / "official"


def official_layout() -> list[tuple[str, list[int], str]]:
    return [tuple(e) for e in json.loads((DATA / "oryon_official_layout.json").read_text())["entries"]]


def reference():
    with safe_open(str(DATA / "oryon_official_heads.safetensors"), "pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}, f.metadata()


def seeded_official_state() -> dict[str, torch.Tensor]:
    """Weights in the authors' layout, drawn as the fixture's metadata says (seed 7, randn * 0.05,
    norm scales 1 + that); the attn_mask buffers are the ones their module computed."""
    refs, meta = reference()
    assert "manual_seed(7)" in meta["weights"] and "* 0.05" in meta["weights"]
    g = torch.Generator().manual_seed(7)
    state = {}
    for name, shape, kind in official_layout():
        if kind == "buffer":
            state[name] = refs["attn_mask_layer0"].clone()
            continue
        t = torch.randn(shape, generator=g) * 0.05
        if len(shape) == 1 and name.endswith(".weight"):
            t = 1 + t
        state[name] = t
    return state


def test_layout_counts_and_key_rules_match_the_authors():
    layout = official_layout()
    params = [(n, s) for n, s, k in layout if k == "param"]
    model = create_model("paper", load_encoders=False)
    own = model.trainable_state_dict()
    assert len(layout) == 136 and sum(torch.Size(s).numel() for _, s in params) == 3_646_593
    assert model.num_trainable_parameters() == 3_646_593
    assert len(own) == len(params)  # their two attn_mask buffers are computed here, not stored
    for name, shape in params:
        ours = official_to_oryon_key(name[len("model."):])
        assert ours in own, name
        assert own[ours].numel() == torch.Size(shape).numel(), name
        assert oryon_to_official_key(ours) == name[len("model."):]


@torch.no_grad()
def test_fusion_and_decoder_match_the_authors_outputs():
    refs, meta = reference()
    model = create_model("paper", load_encoders=False).eval()
    weights = convert_official_state(seeded_official_state(), model)
    for name, module in model.trainable_modules().items():
        module.load_state_dict({k[len(name) + 1:]: v for k, v in weights.heads.items() if k.startswith(name + ".")})

    assert "manual_seed(11)" in meta["inputs"]
    g = torch.Generator().manual_seed(11)
    img = torch.randn(1, 1024, 24, 24, generator=g)
    text = torch.randn(1, 1, 80, 768, generator=g)  # (B, prompts, templates, C)
    g0, g1, g2 = (torch.randn(1, c, s, s, generator=g) for c, s in ((512, 24), (256, 48), (128, 96)))

    fused = model.fusion(img, text[:, 0], g0)
    feats, logits = model.decoder(fused, [g1, g2])
    assert (fused - refs["fusion_out"][:, :, 0]).abs().max() <= 1e-5
    assert (logits - refs["mask_logits"]).abs().max() <= 1e-5
    assert (feats[:, :, ::4, ::4] - refs["featmap_stride4"]).abs().max() <= 1e-5
    # the same through OryonModel (A and Q as one batch), features L2-normalised there
    from oryon.model import EncodedImage

    enc = EncodedImage(img, [g0, g1, g2])
    out = model.forward_features(enc, enc, text[:, 0])
    assert (out["mask_logits_q"] - refs["mask_logits"]).abs().max() <= 1e-5
    ref_feats = torch.nn.functional.normalize(refs["featmap_stride4"], dim=1)
    assert (out["feats_a"][:, :, ::4, ::4] - ref_feats).abs().max() <= 1e-5


def lightning_checkpoint(path: Path, state: dict[str, torch.Tensor]) -> Path:
    """A checkpoint saved like Lightning's: the state dict plus training bookkeeping."""
    torch.save({"epoch": 19, "global_step": 20000, "pytorch-lightning_version": "2.1.2", "state_dict": state,
                "loops": {"fit_loop": {"epoch_progress": {"current": {"completed": 19}}}},
                "optimizer_states": [{"state": {}, "param_groups": [{"lr": 1e-5, "params": [0]}]}],
                "lr_schedulers": [{"last_epoch": 19}], "callbacks": {}}, path)
    return path


def layout_state() -> dict[str, torch.Tensor]:
    """Their key names and shapes (random values) plus a loss buffer the converter must ignore."""
    g = torch.Generator().manual_seed(0)
    state = {n: torch.randn(s, generator=g) for n, s, k in official_layout() if k == "param"}
    mask = reference()[0]["attn_mask_layer0"]
    state.update({n: mask.clone() for n, _, k in official_layout() if k == "buffer"})
    state["feature_loss.weight"] = torch.ones(1)
    return state


def test_import_weights_converts_a_release_zip(tmp_path, capsys):
    state = layout_state()
    ckpt = lightning_checkpoint(tmp_path / "epoch=0019.ckpt", state)
    with zipfile.ZipFile(tmp_path / "oryon_best.zip", "w") as zf:
        zf.write(ckpt, "oryon_best/epoch=0019.ckpt")
    out = tmp_path / "oryon-paper.safetensors"
    assert main(["import-weights", str(tmp_path / "oryon_best.zip"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "134 fusion + decoder tensors" in printed and "no CLIP" in printed and "feature_loss.* (1)" in printed
    tensors, cfg = read_checkpoint(out)
    assert cfg.name == "paper"
    model = create_model("paper", out, load_encoders=False)
    sd = model.trainable_state_dict()
    assert torch.equal(sd["fusion.cost_embed.weight"], state["model.fusion.conv1.weight"])
    assert torch.equal(sd["fusion.visual_proj.weight"][..., 0, 0], state["model.fusion.clip_conv.weight"][..., 0])
    assert torch.equal(sd["fusion.layers.1.text_head.q.weight"], state["model.fusion.layers.1.attention.attention.q.weight"])
    assert torch.equal(sd["decoder.layers.2.conv.4.bias"], state["model.decoder.decoder3.conv.double_conv.4.bias"])
    # the bare .ckpt converts the same
    assert main(["import-weights", str(ckpt), "--out", str(tmp_path / "b.safetensors")]) == 0
    assert torch.equal(read_checkpoint(tmp_path / "b.safetensors")[0]["decoder.head.weight"], tensors["decoder.head.weight"])


@pytest.mark.parametrize("change", ["missing", "extra", "shape"])
def test_import_weights_names_the_keys_that_do_not_fit(tmp_path, capsys, change):
    state = layout_state()
    if change == "missing":
        del state["model.fusion.layers.1.attention.norm2.bias"]
        name = "model.fusion.layers.1.attention.norm2.bias"
    elif change == "extra":
        state["model.decoder.decoder4.up.weight"] = torch.zeros(1)
        name = "model.decoder.decoder4.up.weight"
    else:
        state["model.fusion.conv1.weight"] = torch.zeros(128, 81, 7, 7)
        name = "model.fusion.conv1.weight"
    ckpt = lightning_checkpoint(tmp_path / "epoch=0019.ckpt", state)
    assert main(["import-weights", str(ckpt), "--out", str(tmp_path / "x.safetensors")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and name in err and {"missing": "missing", "extra": "unexpected",
                                                            "shape": "wrong shape"}[change] in err
    assert not (tmp_path / "x.safetensors").exists()


class RunsCode:
    """A pickled object whose unpickling would run a command (creating a marker file)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


def test_import_weights_never_runs_pickled_code(tmp_path):
    """A checkpoint with pickled objects beside its tensors converts, and the objects never come to life."""
    marker = tmp_path / "ran"
    state = layout_state()
    torch.save({"state_dict": state, "hyper_parameters": RunsCode(marker), "hparams_name": Path("x")},
               tmp_path / "epoch=0019.ckpt")
    with pytest.raises(Exception):  # what torch.load(weights_only=True) alone does with it
        torch.load(tmp_path / "epoch=0019.ckpt", weights_only=True)
    assert main(["import-weights", str(tmp_path / "epoch=0019.ckpt"), "--out", str(tmp_path / "x.safetensors")]) == 0
    assert not marker.exists()
    tensors, _ = read_checkpoint(tmp_path / "x.safetensors")
    assert torch.equal(tensors["fusion.cost_embed.weight"], state["model.fusion.conv1.weight"])
    # an old-style (non-zip) torch file with objects is refused, not unpickled
    torch.save({"state_dict": state, "x": RunsCode(marker)}, tmp_path / "old.ckpt", _use_new_zipfile_serialization=False)
    assert main(["import-weights", str(tmp_path / "old.ckpt"), "--out", str(tmp_path / "y.safetensors")]) == 2
    assert not marker.exists()


def test_checkpoint_clip_and_swin_tensors_feed_the_encoders(tmp_path):
    """A converted checkpoint with frozen CLIP / Swin tensors: the encoders take them (tiny configs)."""
    import open_clip
    from safetensors.torch import save_file
    from test_model import TINY_CLIP, TINY_SWIN, tiny_config

    from oryon.io import save_safetensors
    from oryon.model import save_checkpoint
    from oryon.model.factory import checkpoint_metadata

    (tmp_path / "Tiny-CLIP.json").write_text(json.dumps(TINY_CLIP))
    open_clip.add_model_config(tmp_path / "Tiny-CLIP.json")
    torch.manual_seed(5)
    clip = open_clip.create_model("Tiny-CLIP", pretrained=None)
    swin = create_swin(TINY_SWIN, None)
    cfg = tiny_config()
    tensors, _ = read_checkpoint(save_checkpoint(create_model(cfg, load_encoders=False), tmp_path / "heads.safetensors"))
    # the authors' guidance backbone holds the stages up to features.4 only
    guidance = {k: v for k, v in swin.state_dict().items() if k.startswith(tuple(f"features.{i}." for i in range(5)))}
    tensors.update({f"clip.{k}": v.contiguous() for k, v in clip.state_dict().items()})
    tensors.update({f"swin.{k}": v.contiguous() for k, v in guidance.items()})
    path = save_safetensors(tmp_path / "full.safetensors", tensors, checkpoint_metadata(cfg))
    model = create_model(cfg, path)
    assert torch.equal(model.image_encoder.visual.conv1.weight, clip.visual.conv1.weight)
    assert torch.equal(model.text_encoder.clip.token_embedding.weight, clip.token_embedding.weight)
    assert torch.equal(model.image_encoder.swin_features[3][0].norm1.weight, swin.features[3][0].norm1.weight)
    # a file named explicitly wins over the checkpoint's tensors
    other = open_clip.create_model("Tiny-CLIP", pretrained=None)
    save_file({k: v.contiguous() for k, v in other.state_dict().items()}, tmp_path / "other.safetensors")
    model2 = create_model(cfg, path, encoder_weights=EncoderWeights(clip=str(tmp_path / "other.safetensors")))
    assert torch.equal(model2.image_encoder.visual.conv1.weight, other.visual.conv1.weight)
    with pytest.raises(OryonInputError, match="missing"):
        create_swin(TINY_SWIN, None, {k: v for k, v in guidance.items() if not k.startswith("features.4.")})


@pytest.mark.filterwarnings("ignore:paper (encoders|guidance)")
def test_paper_encoders_prepare_images_as_the_authors(tmp_path):
    """Image -> 224 x 224 bilinear (their loader); -> CLIP size bicubic; -> Swin size bicubic with aligned
    corners, ImageNet-normalised (their guidance code). Checked on the inputs the two towers receive."""
    import open_clip
    import torch.nn.functional as F
    from test_model import TINY_CLIP, tiny_config

    (tmp_path / "Tiny-CLIP.json").write_text(json.dumps(TINY_CLIP))
    open_clip.add_model_config(tmp_path / "Tiny-CLIP.json")
    cfg = tiny_config()
    assert cfg.encoder.input_size == 224
    model = create_model(cfg).eval()
    seen = {}
    model.image_encoder.visual.conv1.register_forward_pre_hook(lambda m, a: seen.setdefault("clip", a[0]))
    model.image_encoder.swin_features[0].register_forward_pre_hook(lambda m, a: seen.setdefault("swin", a[0]))
    img = torch.rand(1, 3, 120, 160)
    model.encode_images(img)
    small = F.interpolate(img, size=(224, 224), mode="bilinear", align_corners=False)
    clip_in = F.interpolate(small, size=(64, 64), mode="bicubic", align_corners=False)
    swin_in = F.interpolate(small, size=(64, 64), mode="bicubic", align_corners=True)
    mean, std = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    clip_mean = torch.tensor([0.48145466, 0.4578275, 0.40821073]).view(1, 3, 1, 1)
    clip_std = torch.tensor([0.26862954, 0.26130258, 0.27577711]).view(1, 3, 1, 1)
    assert torch.allclose(seen["swin"], (swin_in - mean) / std, atol=1e-5)
    assert torch.allclose(seen["clip"], (clip_in - clip_mean) / clip_std, atol=1e-5)


def test_import_weights_checks_the_clip_tensors(tmp_path, capsys):
    """CLIP tensors in the checkpoint must be a whole ViT-L/14-336 CLIP (checked on a meta-device model)."""
    state = layout_state()
    state["model.vlm.clip_model.visual.conv1.weight"] = torch.zeros(1024, 3, 14, 14)
    state["model.vlm.clip_model.visual.extra"] = torch.zeros(1)
    ckpt = lightning_checkpoint(tmp_path / "epoch=0019.ckpt", state)
    assert main(["import-weights", str(ckpt), "--out", str(tmp_path / "x.safetensors")]) == 2
    err = capsys.readouterr().err
    assert "missing ln_final.bias" in err and "(+440 more); unexpected visual.extra" in err
    assert len(err.strip().splitlines()) == 1
