"""Model configs as JSON data (``configs/*.json``), ``create_model`` and safetensors checkpoints.

A checkpoint holds the trainable weights (``fusion.*``, ``decoder.*``) and, in its metadata, the
model config as JSON (``oryon_config``), so ``load_checkpoint(path)`` alone rebuilds the model. One
imported from the authors (``oryon.model.official``) may also hold the frozen ``clip.*`` and
``swin.*`` tensors, which the encoders then use.

Format ``oryon-v1`` checkpoints (the shipped lite one) predate the config keys in
``_V1_DEFAULTS``: they were made with those values, which reading fills in.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from oryon.errors import OryonInputError
from oryon.model.decoder import DecoderConfig
from oryon.model.encoders import EncoderConfig, EncoderWeights, build_encoders
from oryon.model.fusion import FusionConfig
from oryon.model.oryon import ModelConfig, OryonModel
from oryon.settings import validate_settings

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
_META_KEY = "oryon_config"
FORMAT = "oryon-v2"
_V1_DEFAULTS = {"encoder": {"input_size": None}, "fusion": {"text_head": "concat_mlp"}}


def list_presets() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.json"))


def _sub(cls, d: dict, where: str):
    if not isinstance(d, dict):
        raise OryonInputError(f"model config section {where!r} must be a JSON object, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    bad = set(d) - names
    if bad:
        raise OryonInputError(f"unknown {where} config keys: {', '.join(sorted(bad))}")
    return cls(**d)


def config_from_dict(d: dict) -> ModelConfig:
    """A ModelConfig from JSON data; unknown keys or values of the wrong type are input errors."""
    if not isinstance(d, dict):
        raise OryonInputError(f"a model config must be a JSON object, got {type(d).__name__}")
    bad = set(d) - {"name", "encoder", "fusion", "decoder"}
    if bad:
        raise OryonInputError(f"unknown model config keys: {', '.join(sorted(bad))}")
    cfg = ModelConfig(
        name=d.get("name", "custom"),
        encoder=_sub(EncoderConfig, d.get("encoder", {}), "encoder"),
        fusion=_sub(FusionConfig, d.get("fusion", {}), "fusion"),
        decoder=_sub(DecoderConfig, d.get("decoder", {}), "decoder"),
    )
    validate_settings(cfg)  # the fields' types (a JSON file may hold anything)
    return cfg


def config_to_dict(cfg: ModelConfig) -> dict:
    return dataclasses.asdict(cfg)


def load_config(preset_or_path: str | Path | dict | ModelConfig) -> ModelConfig:
    """A preset name (``paper``, ``lite``), a JSON file path, a dict or a ``ModelConfig``."""
    if isinstance(preset_or_path, ModelConfig):
        return preset_or_path
    if isinstance(preset_or_path, dict):
        return config_from_dict(preset_or_path)
    path = Path(preset_or_path)
    if not path.suffix and (CONFIG_DIR / f"{path}.json").is_file():
        path = CONFIG_DIR / f"{path}.json"
    if not path.is_file():
        raise OryonInputError(f"no model preset or config file {preset_or_path!r} (presets: {', '.join(list_presets())})")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise OryonInputError(f"{path}: invalid JSON ({e})") from None
    return config_from_dict(d)


def create_model(
    preset_or_config: str | Path | dict | ModelConfig = "lite",
    checkpoint: str | Path | None = None,
    *,
    encoder_weights: EncoderWeights | None = None,
    load_encoders: bool = True,
) -> OryonModel:
    """Build an ``OryonModel``.

    checkpoint: our safetensors file (fusion + decoder) or a shipped registry name (``oryon-lite``);
        its config must match the architecture.
    encoder_weights: frozen weights (``None``: lite uses its bundled packages, paper is random).
        With ``catseg`` set, fusion / decoder also start from CAT-Seg (before ``checkpoint``).
    load_encoders: False builds fusion + decoder only, for training on cached encoder outputs.
    """
    cfg = load_config(preset_or_config)
    tensors = None
    if checkpoint is not None:
        from oryon.model.pretrained import PRETRAINED, pretrained_path

        if isinstance(checkpoint, str) and checkpoint in PRETRAINED:
            checkpoint = pretrained_path(checkpoint)
        tensors, ckpt_cfg = read_checkpoint(checkpoint)
        if config_to_dict(ckpt_cfg) | {"name": cfg.name} != config_to_dict(cfg) | {"name": cfg.name}:
            raise OryonInputError(f"{checkpoint}: saved for another architecture ({ckpt_cfg.name})")
    image_enc = text_enc = None
    if load_encoders:
        image_enc, text_enc = build_encoders(cfg.encoder, _with_frozen_tensors(encoder_weights, tensors))
    model = OryonModel(cfg, image_enc, text_enc)
    if encoder_weights is not None and encoder_weights.catseg is not None:
        from oryon.model.pretrained import load_catseg_heads

        load_catseg_heads(model, encoder_weights.catseg)
    if tensors is not None:
        _load_trainable(model, tensors, checkpoint)
    return model


def _with_frozen_tensors(weights: EncoderWeights | None, tensors: dict | None) -> EncoderWeights | None:
    """``weights`` plus the checkpoint's own ``clip.*`` / ``swin.*`` tensors, where it has them."""
    parts = {}
    for part in ("clip", "swin"):
        sub = {k[len(part) + 1:]: v for k, v in (tensors or {}).items() if k.startswith(part + ".")}
        if sub:
            parts[f"{part}_state"] = sub
    if not parts:
        return weights
    return dataclasses.replace(weights or EncoderWeights(), **parts)


def _load_trainable(model: OryonModel, tensors: dict, where) -> None:
    for name, module in model.trainable_modules().items():
        sub = {k[len(name) + 1:]: v for k, v in tensors.items() if k.startswith(name + ".")}
        try:
            module.load_state_dict(sub, strict=True)
        except RuntimeError as e:
            raise OryonInputError(f"{where}: weights do not fit the model ({str(e).splitlines()[0]})") from None


def save_checkpoint(model: OryonModel, path: str | Path, extra_metadata: dict[str, str] | None = None) -> Path:
    """Write the trainable weights + config to ``path`` (safetensors), atomically."""
    from oryon.io import save_safetensors

    tensors = {k: v.detach().cpu() for k, v in model.trainable_state_dict().items()}
    meta = checkpoint_metadata(model.cfg)
    meta.update({str(k): str(v) for k, v in (extra_metadata or {}).items()})
    return save_safetensors(path, tensors, meta)


def checkpoint_metadata(cfg: ModelConfig) -> dict[str, str]:
    """The metadata every Oryon checkpoint carries: its model config and format version."""
    return {_META_KEY: json.dumps(config_to_dict(cfg)), "format": FORMAT}


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], ModelConfig]:
    """Tensors and config of one of our safetensors checkpoints."""
    from safetensors import safe_open

    path = Path(path)
    if path.suffix != ".safetensors" or not path.is_file():
        raise OryonInputError(f"checkpoint must be an existing .safetensors file: {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            if _META_KEY not in meta:
                raise OryonInputError(f"{path}: not an Oryon checkpoint (no '{_META_KEY}' metadata)")
            tensors = {k: f.get_tensor(k) for k in f.keys()}
        d = json.loads(meta[_META_KEY])
    except OryonInputError:
        raise
    except Exception as e:  # safetensors raises its own error types for a damaged header or body
        reason = (str(e).splitlines() or [type(e).__name__])[0]
        raise OryonInputError(f"{path}: unreadable checkpoint, corrupt or truncated ({reason})") from None
    if meta.get("format") == "oryon-v1":
        for section, defaults in _V1_DEFAULTS.items():
            d[section] = defaults | d.get(section, {})
    return tensors, config_from_dict(d)


def load_checkpoint(
    path: str | Path, *, encoder_weights: EncoderWeights | None = None, load_encoders: bool = True
) -> OryonModel:
    """Rebuild the model from a checkpoint's own config and load its weights."""
    _, cfg = read_checkpoint(path)
    return create_model(cfg, path, encoder_weights=encoder_weights, load_encoders=load_encoders)
