"""Read the tensors of a torch zip file (``torch.save`` since 1.6, Lightning ``.ckpt``) without running
any pickled code.

``torch.load(weights_only=True)`` refuses a file as soon as it meets one object that is not a tensor
or a plain container (a Lightning checkpoint may hold hyper-parameters or callback objects beside
its ``state_dict``). This reader is the fallback: its unpickler resolves only torch's tensor
rebuilding functions and storage types and ``collections.OrderedDict``; every other global becomes an
inert placeholder that is never called with effect, so the file's objects are never constructed
and its code never runs. Tensors anywhere in the file come back; the placeholders are dropped by the
caller (which keeps tensors only).
"""

from __future__ import annotations

import collections
import pickle
import warnings
import zipfile
from pathlib import Path

import torch

from oryon.errors import OryonInputError

_STORAGE_TYPES = {name for name in dir(torch) if name.endswith("Storage")}
_ALLOWED = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): torch._utils._rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): torch._utils._rebuild_parameter,
    ("torch", "Size"): torch.Size,
}


class InertObject:
    """Stands for any pickled object of a class that is not allowed: accepts and ignores everything."""

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        pass

    def __setitem__(self, key, value):
        pass

    def append(self, value):
        pass

    def extend(self, values):
        pass


def _placeholder(module: str, name: str):
    # a fresh subclass per global, so a reader can tell what stood there; nothing of it runs
    return type(f"Inert[{module}.{name}]", (InertObject,), {})


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, zf: zipfile.ZipFile, prefix: str):
        super().__init__(file)
        self.zf, self.prefix = zf, prefix

    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "torch" and name in _STORAGE_TYPES:
            return getattr(torch, name)
        if module == "torch" and name in ("float32", "float16", "bfloat16", "float64", "int64", "int32", "uint8", "bool"):
            return getattr(torch, name)
        return _placeholder(module, name)

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"):
            raise OryonInputError(f"unknown storage record in the checkpoint: {pid!r:.80}")
        _, storage_type, key, _location, _numel = pid
        with warnings.catch_warnings():  # typed storages are what the pickled rebuild calls expect
            warnings.simplefilter("ignore", UserWarning)
            dtype = torch.uint8 if storage_type is torch.UntypedStorage else getattr(storage_type, "dtype", None)
            if not isinstance(dtype, torch.dtype):
                raise OryonInputError(f"unknown storage type in the checkpoint: {storage_type!r:.80}")
            raw = bytearray(self.zf.read(f"{self.prefix}/data/{key}"))
            untyped = torch.UntypedStorage.from_buffer(raw, dtype=torch.uint8) if raw else torch.UntypedStorage(0)
            return torch.storage.TypedStorage(wrap_storage=untyped, dtype=dtype, _internal=True)


def load_torch_zip_restricted(path: str | Path):
    """The top-level object of a torch zip file, with only tensors and plain containers real."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise OryonInputError(f"{path} is not a torch zip file (torch.save since 1.6)")
    with zipfile.ZipFile(path) as zf:
        pkl = [n for n in zf.namelist() if n.endswith("/data.pkl") and n.count("/") == 1]
        if len(pkl) != 1:
            raise OryonInputError(f"{path} is not a torch zip file (no single */data.pkl)")
        prefix = pkl[0].rsplit("/", 1)[0]
        byteorder = f"{prefix}/byteorder"
        if byteorder in zf.namelist() and zf.read(byteorder).decode() != "little":
            raise OryonInputError(f"{path}: big-endian tensors are not supported")
        with zf.open(pkl[0]) as f:
            try:
                return _RestrictedUnpickler(f, zf, prefix).load()
            except (pickle.UnpicklingError, EOFError, KeyError, ValueError, TypeError) as e:
                raise OryonInputError(f"cannot read {path}: {e}") from None
