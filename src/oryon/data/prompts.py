"""Text prompts of dataset objects: the prompt variants of the paper's ablation (Tab. 5) and synonyms.

Variants of an object's prompt (metadata from ``models/objects.json``):
  "full"       its description, e.g. "beige patterned teapot" (default)
  "name"       the name only, "teapot"
  "misleading" same name, wrong description, "large green teapot"
  "object"     the word "object" (unknown object)
"""
from __future__ import annotations

import re

import numpy as np

from oryon.errors import OryonInputError

PROMPT_VARIANTS = ("full", "name", "misleading", "object")


def prompt_variant(meta: dict, variant: str = "full") -> str:
    """The prompt text of one object's metadata for an ablation variant in PROMPT_VARIANTS."""
    if variant not in PROMPT_VARIANTS:
        raise OryonInputError(f"unknown prompt variant {variant!r}; use one of {', '.join(PROMPT_VARIANTS)}")
    name = meta.get("name") or "object"
    if variant == "object":
        return "object"
    if variant == "name":
        return name.lower()
    if variant == "misleading":
        if not meta.get("misleading"):
            raise OryonInputError(f"object {name!r} has no misleading description in objects.json")
        return meta["misleading"]
    return meta.get("description") or name.lower()


def pair_prompt(pair_prompt_text: str, meta: dict, variant: str = "full") -> str:
    """A pair's prompt in an ablation variant: "full" is the pair's own text, the others come from
    its object's metadata (`prompt_variant`)."""
    return pair_prompt_text if variant == "full" else prompt_variant(meta, variant)


def substitute_synonym(prompt: str, meta: dict, rng: np.random.Generator, p: float = 0.5) -> str:
    """Training augmentation: with probability p replace the object's name in `prompt` by a random synonym."""
    synonyms = [s for s in meta.get("synonyms", []) if s]
    name = (meta.get("name") or "").lower()
    if not synonyms or not name or rng.random() >= p:
        return prompt
    pattern = re.compile(re.escape(name), re.I)
    if not pattern.search(prompt):
        return prompt
    return pattern.sub(synonyms[rng.integers(len(synonyms))], prompt, count=1)


MAX_PROMPT_CHARS = 500  # CLIP reads 77 tokens; far longer text is a pasted file, not a description


def check_prompt(prompt) -> str:
    """A usable object description: non-empty text, valid Unicode, no control characters."""
    if not isinstance(prompt, str):
        raise OryonInputError(f"the prompt must be text, got {type(prompt).__name__}")
    if not prompt.strip():
        raise OryonInputError("the prompt is empty: name the object, e.g. --prompt 'red and white mug'")
    try:
        prompt.encode("utf-8")
    except UnicodeEncodeError:
        raise OryonInputError("the prompt is not valid UTF-8 text (check the terminal's encoding)") from None
    if any(ord(ch) < 32 or 127 <= ord(ch) < 160 for ch in prompt):
        raise OryonInputError("the prompt contains control characters: give plain text")
    if len(prompt) > MAX_PROMPT_CHARS:
        raise OryonInputError(f"the prompt has {len(prompt)} characters (at most {MAX_PROMPT_CHARS}): "
                              "describe the object in a few words")
    return prompt
