"""Reading weight files of other projects (frozen encoders, CAT-Seg): tensors only, never pickled code."""
from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from oryon.errors import OryonInputError


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Tensors of a weight file: safetensors, or a torch file read with ``weights_only=True``.

    A torch zip file that also pickles other objects (hyper-parameters, callbacks) is read by
    ``oryon.safe_torch`` instead, which never constructs them; an old-style (non-zip) torch file
    with such objects is refused. A top-level ``state_dict`` / ``model`` entry (Lightning /
    detectron2 checkpoints) is unwrapped.
    """
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"weight file not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        try:
            return load_file(str(path))
        except Exception as e:  # safetensors' own error types for a damaged header or body
            raise OryonInputError(f"{path}: unreadable safetensors file, corrupt or truncated "
                                  f"({(str(e).splitlines() or [type(e).__name__])[0]})") from None
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # pickled objects other than tensors: never unpickled for real
        import zipfile

        if not zipfile.is_zipfile(path):
            raise OryonInputError(f"cannot read {path} as plain tensors (weights_only): {e}") from None
        from oryon.safe_torch import load_torch_zip_restricted

        obj = load_torch_zip_restricted(path)
    for key in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
    if not isinstance(obj, dict):
        raise OryonInputError(f"{path} does not hold a state dict")
    return {k: v for k, v in obj.items() if torch.is_tensor(v)}


def key_list(keys, n: int = 5) -> str:
    """At most n (sorted) key names for a one-line error message."""
    keys = sorted(keys)
    return ", ".join(keys[:n]) + (f" (+{len(keys) - n} more)" if len(keys) > n else "") if keys else "none"
