"""Reading weight files of other projects (frozen encoders, CAT-Seg): tensors only, never pickled code."""
from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from oryon.errors import OryonInputError


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Tensors of a weight file: safetensors, or a torch file read with ``weights_only=True``.

    A top-level ``state_dict`` / ``model`` entry (Lightning / detectron2 checkpoints) is unwrapped.
    """
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"weight file not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # pickled objects other than tensors are refused on purpose
        raise OryonInputError(f"cannot read {path} as plain tensors (weights_only): {e}") from None
    for key in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
    if not isinstance(obj, dict):
        raise OryonInputError(f"{path} does not hold a state dict")
    return {k: v for k, v in obj.items() if torch.is_tensor(v)}
