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
    except RecursionError:
        raise OryonInputError(f"JSON nested too deeply in {path}") from None
    except UnicodeDecodeError:
        raise OryonInputError(f"not a JSON text file: {path}") from None


def save_safetensors(path: str | Path, tensors: dict, metadata: dict[str, str] | None = None) -> Path:
    """Write torch tensors as safetensors, the format of every checkpoint Oryon writes.

    (Oryon reads its own checkpoints only as safetensors; third-party frozen weights may also be
    .pth / .bin / Lightning .ckpt files, read as plain tensors: `oryon.model.weight_files`.)"""
    from safetensors.torch import save_file

    return atomic_write(path, lambda tmp: save_file({k: v.contiguous() for k, v in tensors.items()}, tmp,
                                                    metadata=metadata))


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Make sure `path` is (or can become) a writable folder before any expensive work starts.

    A path that is a file, lies under a file, or sits in a folder we cannot write to is an input error
    naming `option`. Creates the folder (and its parents) when missing.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OryonInputError(f"{option} {path} is a file, not a folder: choose another {option}")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OryonInputError(f"{option} {path} lies under the file {parent}: choose another {option}")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".oryon-write-check.")
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise OryonInputError(f"{option} {path} is not writable: {e.strerror or e}") from None
    return path


def write_file_set(out_dir: str | Path, known_names: tuple[str, ...], write: Callable[[Path], None],
                   commit_name: str) -> list[str]:
    """Write a set of output files into `out_dir` as one unit.

    `write(staging)` writes the files into a hidden staging folder inside `out_dir`; only when it has
    finished are the files of an earlier run (any of `known_names`) removed and the new ones moved in,
    `commit_name` (the file that claims a result, e.g. pose.json) last. So the folder never mixes two
    runs, and a crash leaves either the old set or no `commit_name` at all. Files of other names are
    left alone. Returns the names written. A failing write (full disk, ...) is an input error.
    """
    out = check_output_dir(out_dir)
    staging = Path(tempfile.mkdtemp(dir=out, prefix=".staging-"))
    try:
        try:
            write(staging)
        except OSError as e:
            raise OryonInputError(f"cannot write outputs to {out}: {e.strerror or e}") from None
        new = sorted(p.name for p in staging.iterdir())
        if commit_name in new:  # the claim goes last
            new.remove(commit_name)
            new.append(commit_name)
        for name in (commit_name, *known_names):  # the old claim goes first
            if (out / name).is_file():
                os.remove(out / name)
        for name in new:
            os.replace(staging / name, out / name)
        return new
    finally:
        for leftover in staging.iterdir():
            os.remove(leftover)
        staging.rmdir()


def files_digest(paths) -> str:
    """SHA-256 over the names and bytes of files (missing ones count as absent): a content fingerprint
    that stays the same when a folder is moved and changes when any of the files does."""
    import hashlib

    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode() + b"\0")
        h.update(p.read_bytes() if p.is_file() else b"<absent>")
        h.update(b"\0")
    return h.hexdigest()
