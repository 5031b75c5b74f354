"""Reading pickles that should only hold numpy arrays and plain Python values (NOCS ground truth).

`pickle.load` runs whatever the file names; this unpickler resolves only the few globals a pickled
numpy array needs and refuses every other one with a clear error, so a hostile file cannot execute code.
"""
from __future__ import annotations

import pickle
from pathlib import Path

from oryon.errors import OryonInputError

# (module, name) pairs a pickled ndarray / numpy scalar / dtype refers to (numpy 1.x and 2.x names)
_NUMPY_GLOBALS = {
    (module, name)
    for module in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name in ("_reconstruct", "scalar")
} | {("numpy", "ndarray"), ("numpy", "dtype"),
     ("_codecs", "encode")}   # how protocol-2 pickles written by Python 3 store bytes (array buffers)
_BUILTINS = {"list", "dict", "tuple", "set", "frozenset", "int", "float", "complex", "bool", "str", "bytes",
             "bytearray"}


class NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickler that allows numpy arrays, numpy scalars and builtin containers, nothing else."""

    def find_class(self, module: str, name: str):
        if (module, name) in _NUMPY_GLOBALS:
            import numpy as np  # noqa: F401  (resolved through the normal machinery below)

            return super().find_class(module, name)
        if module in ("builtins", "__builtin__") and name in _BUILTINS:
            return super().find_class("builtins", name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def load_numpy_pickle(path: str | Path):
    """The object in a pickle of numpy arrays and builtins; Python 2 pickles (latin-1) work too.

    Anything else (classes, functions, truncated files) is an OryonInputError naming the file.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return NumpyOnlyUnpickler(f, encoding="latin1").load()
    except OSError as e:
        raise OryonInputError(f"cannot read {path}: {e.strerror or e}") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError, TypeError) as e:
        raise OryonInputError(f"{path} is not a plain pickle of numpy arrays ({e})") from None
