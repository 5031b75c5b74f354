"""Image-level training augmentation: photometric jitter, and recolouring a target with its prompt.

Recolouring rotates the hue of the target's pixels and rewrites the colour words of its prompt the
same way, so colour words are learnt from the pixels rather than from the object's identity: a word
becomes the name (`colour_name`) most of the target's pixels of that word get after the rotation,
or, where no pixel has that name (lighting), the name of the word's reference colour rotated.
White, grey and black stay as they are under a hue rotation, and so do their words.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from oryon.data.descriptions import COLOUR_WORD, colour_name, colour_names
from oryon.settings import setting, validate_settings

# a typical RGB of each colour word (inside its `colour_name` band)
REFERENCE_RGB = {"white": (235, 235, 235), "black": (20, 20, 20), "grey": (128, 128, 128), "red": (200, 30, 30),
                 "orange": (230, 120, 20), "yellow": (230, 210, 30), "green": (40, 170, 50), "blue": (30, 70, 200),
                 "purple": (120, 40, 170), "pink": (230, 80, 170), "brown": (110, 70, 30),
                 "beige": (225, 205, 165)}


@dataclass
class ColourAugmentConfig:
    """How each augmented copy of a training pair is made (both views get the same recolouring)."""

    recolour_prob: float = setting(0.5, ge=0.0, le=1.0)   # rotate the target's hue (and its prompt's words)
    brightness: float = setting(0.3, ge=0.0, le=1.0)      # factors drawn in [1 - x, 1 + x]
    contrast: float = setting(0.3, ge=0.0, le=1.0)
    saturation: float = setting(0.3, ge=0.0, le=1.0)
    hue_deg: float = setting(7.0, ge=0.0, le=180.0)       # whole-image hue shift, small

    def __post_init__(self) -> None:
        validate_settings(self)


def rotate_hue(rgb: np.ndarray, degrees: float, mask: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 with the hue of the pixels in `mask` (H, W) bool (all if None) rotated."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)  # hue in 0..255 for 0..360 degrees
    shifted = hsv.copy()
    shifted[..., 0] = ((hsv[..., 0].astype(np.int32) + int(round(degrees * 256 / 360))) % 256).astype(np.uint8)
    out = cv2.cvtColor(shifted, cv2.COLOR_HSV2RGB_FULL)
    return out if mask is None else np.where(mask[..., None], out, rgb)


def recolour_word(word: str, degrees: float) -> str:
    """The colour word that names `word`'s reference colour after a hue rotation."""
    rgb = np.array(REFERENCE_RGB[word.lower()], np.uint8)[None, None]
    return colour_name(rotate_hue(rgb, degrees)[0, 0])


def recolour_prompt(prompt: str, degrees: float, pixels: np.ndarray | None = None) -> str:
    """`prompt` with each colour word replaced by its name after a hue rotation ("red and white mug",
    120 -> "green and white mug"); a repeated result ("red and green" -> "green and green") is kept once.

    pixels: (N, 3) uint8 colours of the target before the rotation; a word then becomes what most of
    its pixels are called after it (see the module doc), else `recolour_word`.
    """
    mapping = {}
    if pixels is not None and len(pixels):
        pixels = np.asarray(pixels, np.uint8).reshape(-1, 1, 3)
        before = colour_names(pixels[:, 0])
        after = colour_names(rotate_hue(pixels, degrees)[:, 0])
        for word in set(before):
            names, counts = np.unique(after[before == word], return_counts=True)
            mapping[word] = str(names[np.argmax(counts)])
    out = COLOUR_WORD.sub(lambda m: mapping.get(m.group(1).lower()) or recolour_word(m.group(1), degrees), prompt)
    return re.sub(r"\b(\w+) and \1\b", r"\1", out)


def photometric_jitter(rgb: np.ndarray, cfg: ColourAugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, saturation and a small hue shift of the whole (H, W, 3) uint8 image."""
    img = rgb.astype(np.float32)
    img *= rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
    mean = img.mean()
    img = (img - mean) * rng.uniform(1 - cfg.contrast, 1 + cfg.contrast) + mean
    grey = img @ np.array([0.299, 0.587, 0.114], np.float32)
    img = (img - grey[..., None]) * rng.uniform(1 - cfg.saturation, 1 + cfg.saturation) + grey[..., None]
    out = np.clip(img, 0, 255).astype(np.uint8)
    return rotate_hue(out, rng.uniform(-cfg.hue_deg, cfg.hue_deg)) if cfg.hue_deg > 0 else out


def draw_recolouring(prompt: str, cfg: ColourAugmentConfig, rng: np.random.Generator) -> float | None:
    """A hue rotation (degrees) that changes at least one colour word of `prompt`, or None (no recolour
    this time, or a prompt with no chromatic word to change)."""
    if rng.random() >= cfg.recolour_prob:
        return None
    for degrees in rng.permutation(np.arange(60, 301, 30)):
        if recolour_prompt(prompt, float(degrees)) != prompt:
            return float(degrees)
    return None
