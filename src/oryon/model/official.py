"""The authors' released Oryon checkpoint (jcorsetti/oryon, ``oryon_best.zip``) -> our paper preset.

Their Lightning checkpoint (``epoch=0019.ckpt``) holds, under ``state_dict``:

- ``model.fusion.*`` / ``model.decoder.*``: the trained fusion and decoder (136 entries, two of them
  the shifted-window ``attn_mask`` buffers; 3,646,593 parameters). Every one is mapped by the rules
  of ``oryon.model.official_keys`` onto ``fusion.*`` / ``decoder.*`` of our paper preset; a missing,
  unexpected or misshapen tensor is an error that names it.
- ``model.vlm.clip_model.*``: CAT-Seg's fine-tuned CLIP ViT-L/14@336 (OpenAI names, which are
  open_clip's), kept as ``clip.*``.
- ``model.guidance_backbone.*``: torchvision ``swin_b`` (DEFAULT weights) up to ``features.4``, the
  stages the guidance uses, kept as ``swin.*``.

The converted safetensors file carries the paper config in its metadata like any of our
checkpoints; ``create_model("paper", FILE)`` then also takes the CLIP and Swin tensors from it.
CAT-Seg's ``catseg.pth`` uses the same module names after the authors' prefix renames
(``catseg_to_official_key``), so ``oryon.model.pretrained`` maps it with these rules too.
"""

from __future__ import annotations

import re
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from oryon.errors import OryonInputError
from oryon.model.fusion import shifted_window_mask
from oryon.model.official_keys import official_to_oryon_key, oryon_to_official_key
from oryon.model.weight_files import key_list, load_state_dict_file

PREFIX = "model."
CLIP_PREFIX = "vlm.clip_model."
SWIN_PREFIX = "guidance_backbone."

# their shifted-window masks are buffers computed from the grid; ours are computed on the fly
_ATTN_MASK = re.compile(r"fusion\.layers\.(\d+)\.swin_block\.block_2\.attn_mask")


def _fit_shape(value: Tensor, shape: torch.Size) -> Tensor | None:
    """``value`` in ``shape``: same shape, or a Conv1d k=1 weight (O, I, 1) for a Conv2d 1x1 (O, I, 1, 1)."""
    if value.shape == shape:
        return value
    if tuple(shape) == (*value.shape, 1) and value.shape[-1] == 1:
        return value.reshape(shape)
    return None


@dataclass
class OfficialWeights:
    """Converted tensors with our names: ``fusion.*`` / ``decoder.*`` and, when the checkpoint had
    them, ``clip.*`` and ``swin.*``; ``ignored``: prefixes of other entries and their counts."""

    heads: dict[str, Tensor]
    clip: dict[str, Tensor] = field(default_factory=dict)
    swin: dict[str, Tensor] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)

    def tensors(self) -> dict[str, Tensor]:
        out = dict(self.heads)
        out.update({f"clip.{k}": v for k, v in self.clip.items()})
        out.update({f"swin.{k}": v for k, v in self.swin.items()})
        return out


def convert_official_state(state: dict[str, Tensor], model, where: str = "checkpoint") -> OfficialWeights:
    """The authors' state dict (keys with ``model.``) -> ``OfficialWeights`` for ``model`` (an
    ``OryonModel`` of the paper architecture; only its fusion / decoder shapes are read).

    Raises ``OryonInputError`` naming every missing, unexpected or misshapen fusion / decoder tensor.
    """
    own = model.trainable_state_dict()
    heads, unexpected, misshapen, ignored = {}, [], [], {}
    clip, swin = {}, {}
    for key, value in state.items():
        short = key[len(PREFIX):] if key.startswith(PREFIX) else None
        if short is None or not short.startswith((CLIP_PREFIX, SWIN_PREFIX, "fusion.", "decoder.")):
            group = key.split(".")[0] if short is None else PREFIX + short.split(".")[0]
            ignored[group + ".*"] = ignored.get(group + ".*", 0) + 1  # e.g. the loss or solver modules
        elif short.startswith(CLIP_PREFIX):
            clip[short[len(CLIP_PREFIX):]] = value
        elif short.startswith(SWIN_PREFIX):
            swin[short[len(SWIN_PREFIX):]] = value
        else:
            m = _ATTN_MASK.fullmatch(short)
            if m and int(m.group(1)) < len(model.fusion.layers):
                blk, grid = model.fusion.layers[int(m.group(1))].shifted_attn, model.cfg.grid
                ours = shifted_window_mask(grid, grid, blk.ws, blk.shift)
                if ours.shape != value.shape or not torch.equal(ours, value.float()):
                    misshapen.append(f"{key} (not the mask of a {grid}x{grid} grid, window {blk.ws})")
                continue
            target = official_to_oryon_key(short)
            if target is None or target not in own:
                unexpected.append(key)
                continue
            fitted = _fit_shape(value, own[target].shape)
            if fitted is None:
                misshapen.append(f"{key} {tuple(value.shape)} (expected {tuple(own[target].shape)})")
                heads[target] = None  # seen, not missing
                continue
            heads[target] = fitted.float().contiguous()
    missing = [PREFIX + (oryon_to_official_key(k) or k) for k in own if k not in heads]
    problems = []
    if missing:
        problems.append(f"missing {key_list(missing)}")
    if unexpected:
        problems.append(f"unexpected {key_list(unexpected)}")
    if misshapen:
        problems.append(f"wrong shape {key_list(misshapen)}")
    if problems:
        raise OryonInputError(f"{where}: not the authors' Oryon fusion + decoder: {'; '.join(problems)}")
    return OfficialWeights(heads, clip, swin, ignored)


def read_official_checkpoint(path: str | Path) -> dict[str, Tensor]:
    """Tensors of the authors' checkpoint: the ``.ckpt`` itself or a zip holding one (``oryon_best.zip``).

    Read with ``torch.load(weights_only=True)`` (plain tensors and containers only, never arbitrary
    objects); the Lightning ``state_dict`` entry is unwrapped.
    """
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"checkpoint not found: {path}")
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            if not any(n.endswith("data.pkl") for n in names):  # not itself a torch file: a release zip
                inner = [n for n in names if n.endswith((".ckpt", ".pth", ".pt")) and not n.startswith("__MACOSX")]
                if len(inner) != 1:
                    raise OryonInputError(f"{path}: expected one .ckpt inside the zip, found {len(inner) or 'none'}"
                                          + (f" ({key_list(inner)})" if inner else ""))
                with tempfile.TemporaryDirectory() as tmp:
                    extracted = Path(zf.extract(inner[0], tmp))
                    return load_state_dict_file(extracted)
    return load_state_dict_file(path)


def import_official_checkpoint(src: str | Path, out: str | Path) -> tuple[Path, OfficialWeights]:
    """Convert the authors' checkpoint ``src`` into our safetensors checkpoint ``out`` (paper preset).

    CLIP tensors, when present, must fit the paper's CLIP exactly (checked on a model built on the
    meta device, so without allocating its weights).
    """
    from oryon.io import save_safetensors
    from oryon.model.factory import checkpoint_metadata, create_model

    out = Path(out)
    if out.suffix != ".safetensors":
        raise OryonInputError(f"--out must be a .safetensors file, got {out}")
    model = create_model("paper", load_encoders=False)
    weights = convert_official_state(read_official_checkpoint(src), model, where=str(src))
    if weights.clip:
        _check_clip(weights.clip, model.cfg.encoder.image_model, str(src))
    meta = checkpoint_metadata(model.cfg)
    meta.update({"source": f"jcorsetti/oryon release checkpoint {Path(src).name}",
                 "parts": ",".join(p for p, d in (("heads", weights.heads), ("clip", weights.clip),
                                                  ("swin", weights.swin)) if d)})
    return save_safetensors(out, weights.tensors(), meta), weights


def _check_clip(clip: dict[str, Tensor], model_name: str, where: str) -> None:
    import open_clip

    with torch.device("meta"):
        ref = open_clip.create_model(model_name, pretrained=None, device="meta").state_dict()
    missing = [k for k in ref if k not in clip]
    unexpected = [k for k in clip if k not in ref]
    misshapen = [k for k in ref if k in clip and clip[k].shape != ref[k].shape]
    if missing or unexpected or misshapen:
        raise OryonInputError(
            f"{where}: {PREFIX}{CLIP_PREFIX}* is not a {model_name} CLIP: missing {key_list(missing)}; "
            f"unexpected {key_list(unexpected)}; wrong shape {key_list(misshapen)}")
