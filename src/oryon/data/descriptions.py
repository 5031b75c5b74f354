"""Words for prompts: an object's colour names (from its surface colours) and its text description."""
from __future__ import annotations

import colorsys
import hashlib

import numpy as np

COLOUR_WORDS = ["white", "black", "grey", "red", "orange", "yellow", "green", "blue", "purple", "pink",
                 "brown", "beige"]



def colour_name(rgb: np.ndarray) -> str:
    """Basic colour word of one (3,) uint8 RGB colour (HSV rules)."""
    h, s, v = colorsys.rgb_to_hsv(*(np.asarray(rgb, dtype=np.float64) / 255.0))
    h *= 360
    if v < 0.18:
        return "black"
    if s < 0.15:
        return "white" if v > 0.78 else "grey"
    if 15 <= h < 70 and s < 0.35 and v > 0.7:
        return "beige"
    if 10 <= h < 45 and v < 0.6:
        return "brown"
    for hi, name in ((12, "red"), (40, "orange"), (70, "yellow"), (165, "green"), (255, "blue"), (290, "purple"),
                     (340, "pink"), (361, "red")):
        if h < hi:
            return name
    return "red"


def dominant_colours(colours: np.ndarray, min_share: float = 0.2, k: int = 2) -> list[str]:
    """Up to k colour words covering at least `min_share` of (N, 3) surface colour samples."""
    names = [colour_name(c) for c in colours]
    words, counts = np.unique(names, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    top = [words[i] for i in order if counts[i] >= min_share * len(names)][:k]
    return top or [words[order[0]]]


def describe(name: str, size_mm: np.ndarray, colours: list[str], patterned: bool) -> tuple[str, str]:
    """(description, misleading description): colour + size / shape words + name, and a wrong version."""
    w, d, h = size_mm
    diameter = float(np.linalg.norm(size_mm))
    size = "small" if diameter < 120 else "large" if diameter > 350 else ""
    shape = "tall" if h > 1.8 * max(w, d) else "flat" if h < 0.2 * min(w, d) else ""
    colour = " and ".join(colours)
    desc = " ".join(x for x in (size, colour, "patterned" if patterned else "", shape, name.lower()) if x)
    # misleading: same name, the opposite size and colours the object does not have
    digest = int(hashlib.md5(name.encode()).hexdigest(), 16)
    wrong = [c for c in COLOUR_WORDS if c not in colours and not ({c, *colours} <= {"white", "grey", "beige"})]
    wrong_colour = wrong[digest % len(wrong)]
    wrong_size = "large" if size != "large" else "small"
    wrong_shape = "flat" if shape == "tall" else "tall" if shape == "flat" else ""
    return desc, " ".join(x for x in (wrong_size, wrong_colour, wrong_shape, name.lower()) if x)
