"""Declared settings: every config field states its type and, where it matters, its valid range or
choices next to its default, and one shared validator checks them (CLI overrides, JSON, Python API).

    @dataclass
    class MatchingConfig:
        max_matches: int = setting(500, ge=1)

        def __post_init__(self):
            validate_settings(self)

Types are strict where a slip would be silent: a bool field takes only True/False (not 1 or "yes"),
an int field no bool or float, a float field a finite number (no NaN, no infinity, no bool).
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from typing import Any, Callable

from oryon.errors import OryonInputError

_BOUNDS = {"ge": (">=", lambda v, b: v >= b), "gt": (">", lambda v, b: v > b),
           "le": ("<=", lambda v, b: v <= b), "lt": ("<", lambda v, b: v < b)}


def setting(default: Any = dataclasses.MISSING, *, factory: Callable[[], Any] | Any = dataclasses.MISSING,
            ge: float | None = None, gt: float | None = None, le: float | None = None, lt: float | None = None,
            choices: tuple | None = None, ordered: bool = False,
            check: Callable[[Any], str | None] | None = None):
    """A dataclass field with its valid values.

    ge / gt / le / lt: numeric bounds (for tuples: on every element); choices: the allowed values;
    ordered: a (low, high) range must have low <= high; check: value -> None, or the reason it is wrong.
    """
    meta = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt), ("choices", choices),
                              ("check", check)) if v is not None}
    if ordered:
        meta["ordered"] = True
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_error(value, typ) -> str | None:
    """Why `value` is not of the annotated type `typ` (None: it is)."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        reasons = [_type_error(value, a) for a in args if a is not type(None)]
        return None if any(r is None for r in reasons) else reasons[0]
    if origin is typing.Literal:
        return None if value in args else f"must be one of {', '.join(map(repr, args))}"
    if typ is bool:
        return None if isinstance(value, bool) else "must be true or false"
    if typ is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        return None if ok else "must be a whole number"
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return "must be a number"
        return None if math.isfinite(value) else "must be a finite number"
    if typ is str:
        return None if isinstance(value, str) else "must be text"
    if origin in (tuple, list):
        if not isinstance(value, (tuple, list)):
            return f"must be a list of {len(args) if origin is tuple and Ellipsis not in args else 'some'} values"
        elem = [a for a in args if a is not Ellipsis]
        if origin is tuple and Ellipsis not in args and len(value) != len(args):
            return f"must have {len(args)} values, got {len(value)}"
        for i, v in enumerate(value):
            reason = _type_error(v, elem[min(i, len(elem) - 1)]) if elem else None
            if reason:
                return f"value {i + 1} {reason}"
    return None


def _numbers(value) -> list:
    if isinstance(value, (tuple, list)):
        return [v for v in value if isinstance(v, numbers.Real) and not isinstance(v, bool)]
    return [value] if isinstance(value, numbers.Real) and not isinstance(value, bool) else []


def check_setting(name: str, value, typ, meta: typing.Mapping) -> None:
    """Raise OryonInputError naming `name` when `value` breaks its type or declared range."""
    reason = _type_error(value, typ)
    if reason is None and "choices" in meta and value not in meta["choices"]:
        reason = f"choose one of {', '.join(map(str, meta['choices']))}"
    if reason is None:
        for key, (sign, ok) in _BOUNDS.items():
            if key in meta and not all(ok(v, meta[key]) for v in _numbers(value)):
                reason = f"must be {sign} {meta[key]}"
                break
    if reason is None and meta.get("ordered") and value is not None and value[0] > value[1]:
        reason = "must be a (low, high) range with low <= high"
    if reason is None and "check" in meta and value is not None:
        reason = meta["check"](value)
    if reason:
        raise OryonInputError(f"setting {name}={value!r}: {reason}")


def validate_settings(cfg, prefix: str = "") -> None:
    """Check every field of the dataclass `cfg` (nested sections included) against its declaration."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            validate_settings(value, f"{prefix}{f.name}.")
        else:
            check_setting(prefix + f.name, value, hints[f.name], f.metadata)


def torch_device_problem(name: str) -> str | None:
    """Why the torch device `name` cannot be used here ("cpu", "cuda", "cuda:1", "mps"); None if it can."""
    if name == "cpu":
        return None
    import torch

    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        return "not a device name (cpu, cuda, cuda:1, mps)"
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            return "no CUDA GPU is available on this machine: use device=cpu"
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            return f"this machine has {torch.cuda.device_count()} CUDA GPU(s)"
        return None
    if dev.type == "mps":
        return None if torch.backends.mps.is_available() else "MPS is not available on this machine: use device=cpu"
    return None if dev.type == "cpu" else f"device type {dev.type!r} is not supported: use cpu, cuda or mps"
