"""Oryon: open-vocabulary object 6D pose estimation from two RGB-D views and a text prompt.

The public API, imported on first use so that ``import oryon`` stays cheap (no torch)::

    from oryon import OryonPipeline, load_view
    pipe = OryonPipeline.from_pretrained("lite", device="cpu")
    result = pipe(load_view("A.png", "A_depth.png", "A_K.json"), load_view(...), "red mug")

Importing Oryon changes nothing process-wide (environment, numpy options, logging handlers); the
``oryon`` command sets its own environment in `oryon.cli.main`.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "OryonPipeline": "oryon.pipeline",
    "PoseResult": "oryon.pipeline",
    "PipelineConfig": "oryon.config",
    "View": "oryon.data.view",
    "load_view": "oryon.data.view",
    "OryonInputError": "oryon.errors",
}
__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value  # later look-ups skip __getattr__
        return value
    raise AttributeError(f"module 'oryon' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
