"""Key names of the authors' Oryon checkpoints (jcorsetti/oryon) and of CAT-Seg's, mapped to ours.

The renaming rules alone, with no model code, so that ``oryon.model.pretrained`` (CAT-Seg weights) and
``oryon.model.official`` (the authors' release) share them without an import cycle.
"""
from __future__ import annotations

import re

# (authors' key, our key); placeholders: {i} a layer index, {p} the rest of the name. The first rule
# that matches wins, in both directions, so specific rules come before general ones.
_RULES = [
    ("fusion.clip_conv.{p}", "fusion.visual_proj.{p}"),  # Conv1d k=1 there, Conv2d 1x1 here
    ("fusion.conv1.{p}", "fusion.cost_embed.{p}"),
    ("fusion.guidance_projection.{p}", "fusion.guidance_proj.{p}"),
    ("fusion.text_guidance_projection.{p}", "fusion.text_guidance_proj.{p}"),
    ("fusion.layers.{i}.swin_block.guidance_norm.{p}", "fusion.layers.{i}.guidance_norm.{p}"),
    ("fusion.layers.{i}.swin_block.block_1.mlp.fc1.{p}", "fusion.layers.{i}.window_attn.mlp.0.{p}"),
    ("fusion.layers.{i}.swin_block.block_1.mlp.fc2.{p}", "fusion.layers.{i}.window_attn.mlp.2.{p}"),
    ("fusion.layers.{i}.swin_block.block_1.{p}", "fusion.layers.{i}.window_attn.{p}"),
    ("fusion.layers.{i}.swin_block.block_2.mlp.fc1.{p}", "fusion.layers.{i}.shifted_attn.mlp.0.{p}"),
    ("fusion.layers.{i}.swin_block.block_2.mlp.fc2.{p}", "fusion.layers.{i}.shifted_attn.mlp.2.{p}"),
    ("fusion.layers.{i}.swin_block.block_2.{p}", "fusion.layers.{i}.shifted_attn.{p}"),
    ("fusion.layers.{i}.attention.attention.{qkv}.{p}", "fusion.layers.{i}.text_head.{qkv}.{p}"),
    ("fusion.layers.{i}.attention.MLP.{p}", "fusion.layers.{i}.text_head.mlp.{p}"),
    ("fusion.layers.{i}.attention.{norm}.{p}", "fusion.layers.{i}.text_head.{norm}.{p}"),
    ("decoder.decoder_guidance_projection.{p}", "decoder.guidance_proj.{p}"),
    *[(f"decoder.decoder{n + 1}.up.{{p}}", f"decoder.layers.{n}.up.{{p}}") for n in range(3)],
    *[(f"decoder.decoder{n + 1}.conv.double_conv.{{p}}", f"decoder.layers.{n}.conv.{{p}}") for n in range(3)],
    ("decoder.head.{p}", "decoder.head.{p}"),
]
_FIELDS = {"i": r"\d+", "p": r".+", "qkv": "[qkv]", "norm": "norm[12]"}


def _compile(template: str) -> re.Pattern:
    out = re.escape(template)
    for name, pattern in _FIELDS.items():
        out = out.replace(re.escape(f"{{{name}}}"), f"(?P<{name}>{pattern})")
    return re.compile(out)


_FORWARD = [(_compile(a), b) for a, b in _RULES]
_BACKWARD = [(_compile(b), a) for a, b in _RULES]


def _apply(rules, key: str) -> str | None:
    for pattern, target in rules:
        m = pattern.fullmatch(key)
        if m:
            return target.format(**m.groupdict())
    return None


def official_to_oryon_key(key: str) -> str | None:
    """Authors' key without ``model.`` (``fusion.conv1.weight``) -> ours, ``None`` if not a weight of ours."""
    return _apply(_FORWARD, key)


def oryon_to_official_key(key: str) -> str | None:
    """Inverse of ``official_to_oryon_key`` (used to name missing tensors in the authors' terms)."""
    return _apply(_BACKWARD, key)


def catseg_to_official_key(key: str) -> str | None:
    """CAT-Seg key after ``sem_seg_head.predictor.`` -> the authors' name, with their renames:
    ``transformer`` -> ``fusion``, then ``fusion.decoder`` -> ``decoder.decoder``, ``fusion.head`` ->
    ``decoder.head``; ``clip_model`` -> ``vlm.clip_model``. ``None`` for other keys."""
    if key.startswith("clip_model."):
        return "vlm." + key
    if not key.startswith("transformer."):
        return None
    key = "fusion." + key[len("transformer."):]
    if key.startswith("fusion.decoder"):
        return "decoder.decoder" + key[len("fusion.decoder"):]
    if key.startswith("fusion.head."):
        return "decoder." + key[len("fusion."):]
    return key
