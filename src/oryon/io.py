"""Atomic file output: every file Oryon writes goes through a temp file in the same folder and a
rename, so an interrupted job never leaves half a file (and a rerun can trust what exists)."""
from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from oryon.errors import OryonInputError


def atomic_write(path: str | Path, write: Callable[[str], None]) -> Path:
    """Call `write(tmp_path)` on a temp file beside `path`, then rename it to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are ordinary files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def write_json_atomic(path: str | Path, obj) -> Path:
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1)
    return atomic_write(path, write)


def read_json(path: str | Path):
    """Parse a JSON file; a missing or malformed file is an input error with its path."""
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"missing file: {path}")
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise OryonInputError(f"malformed JSON in {path}: {e}") from None
    except UnicodeDecodeError:
        raise OryonInputError(f"not a JSON text file: {path}") from None


def save_safetensors(path: str | Path, tensors: dict, metadata: dict[str, str] | None = None) -> Path:
    """Write torch tensors as safetensors, the format of every checkpoint Oryon writes.

    (Oryon reads its own checkpoints only as safetensors; third-party frozen weights may also be
    .pth / .bin / Lightning .ckpt files, read as plain tensors: `oryon.model.weight_files`.)"""
    from safetensors.torch import save_file

    return atomic_write(path, lambda tmp: save_file({k: v.contiguous() for k, v in tensors.items()}, tmp,
                                                    metadata=metadata))
