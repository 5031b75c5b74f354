"""CLIP's 80 ImageNet prompt templates, into which the text encoders expand every prompt."""
from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path

from oryon.errors import OryonInputError


@lru_cache(maxsize=1)
def clip_templates() -> tuple[str, ...]:
    """CLIP's 80 ImageNet prompt templates as format strings ("a bad photo of a {}.", ...), from open_clip.

    Its ``zero_shot_metadata`` module is plain Python; it is loaded by file so that asking for the
    templates does not import open_clip's package (and torch with it).
    """
    spec = importlib.util.find_spec("open_clip")
    if spec is None or not spec.submodule_search_locations:
        raise OryonInputError("open_clip_torch is not installed: pip install open_clip_torch")
    path = Path(spec.submodule_search_locations[0]) / "zero_shot_metadata.py"
    mod_spec = importlib.util.spec_from_file_location("_open_clip_zero_shot_metadata", path)
    module = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(module)
    return tuple(t("{}") for t in module.OPENAI_IMAGENET_TEMPLATES)


def apply_templates(text: str, templates: tuple[str, ...] | None = None) -> list[str]:
    """One prompt per template (80 by default)."""
    return [t.format(text) for t in (templates or clip_templates())]
