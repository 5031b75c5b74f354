"""Words for prompts: an object's colour names (from its surface colours) and its text description."""
from __future__ import annotations

import hashlib
import re

import numpy as np

COLOUR_WORDS = ["white", "black", "grey", "red", "orange", "yellow", "green", "blue", "purple", "pink",
                 "brown", "beige"]
COLOUR_CODE = {w: i for i, w in enumerate(COLOUR_WORDS)}  # word -> its index, as `colour_codes` gives

# an object is called small / large when its bounding-box diagonal is below / above this (mm)
SIZE_WORDS_MM = {"small": 120.0, "large": 350.0}
SIZE_WORD = re.compile(r"\b(small|large)\b", re.I)
# an upright object is called tall / flat when its height is above / below this times its width
SHAPE_WORD_RATIOS = {"tall": 1.8, "flat": 0.2}
SHAPE_WORD = re.compile(r"\b(tall|flat)\b", re.I)
COLOUR_WORD = re.compile(r"\b(" + "|".join(COLOUR_WORDS) + r")\b", re.I)  # a colour word in a prompt


def prompt_colour_words(prompt: str) -> set[str]:
    """The colour words a prompt names ("red and white small mug" -> {"red", "white"})."""
    return {w.lower() for w in COLOUR_WORD.findall(prompt)}


def _first_word(pattern: re.Pattern, prompt: str) -> str | None:
    found = pattern.search(prompt)
    return found.group(1).lower() if found else None


def prompt_size_word(prompt: str) -> str | None:
    """The size word a prompt says ("small red mug" -> "small"), None without one."""
    return _first_word(SIZE_WORD, prompt)


def prompt_shape_word(prompt: str) -> str | None:
    """The shape word a prompt says ("black tall wine bottle" -> "tall"), None without one."""
    return _first_word(SHAPE_WORD, prompt)


def colour_codes(rgb: np.ndarray) -> np.ndarray:
    """Basic colour words of (N, 3) uint8 RGB colours (HSV rules) as (N,) indices into COLOUR_WORDS."""
    c = np.asarray(rgb, dtype=np.float64).reshape(-1, 3) / 255.0
    v, lo = c.max(1), c.min(1)
    s = np.where(v > 0, (v - lo) / np.where(v > 0, v, 1), 0.0)
    span = np.where(v > lo, v - lo, 1.0)
    r, g, b = ((v - c[:, k]) / span for k in range(3))
    h = np.where(c[:, 0] == v, b - g, np.where(c[:, 1] == v, 2.0 + r - b, 4.0 + g - r))
    h = np.where(v > lo, (h / 6.0) % 1.0, 0.0) * 360
    code = COLOUR_CODE
    hue_bands = np.array([12, 40, 70, 165, 255, 290, 340, 361])
    hue_words = np.array([code[w] for w in ("red", "orange", "yellow", "green", "blue", "purple", "pink", "red")])
    words = hue_words[np.minimum(np.searchsorted(hue_bands, h, side="right"), len(hue_bands) - 1)]
    words = np.where((10 <= h) & (h < 45) & (v < 0.6), code["brown"], words)
    words = np.where((15 <= h) & (h < 70) & (s < 0.35) & (v > 0.7), code["beige"], words)
    words = np.where(s < 0.15, np.where(v > 0.78, code["white"], code["grey"]), words)
    return np.where(v < 0.18, code["black"], words)


def colour_names(rgb: np.ndarray) -> np.ndarray:
    """Basic colour words of (N, 3) uint8 RGB colours (HSV rules) -> (N,) str array."""
    return np.array(COLOUR_WORDS)[colour_codes(rgb)]


def colour_name(rgb: np.ndarray) -> str:
    """Basic colour word of one (3,) uint8 RGB colour (see `colour_names`)."""
    return str(colour_names(np.asarray(rgb)[None])[0])


def dominant_colours(colours: np.ndarray, min_share: float = 0.2, k: int = 2) -> list[str]:
    """Up to k colour words covering at least `min_share` of (N, 3) surface colour samples."""
    names = colour_names(colours)
    words, counts = np.unique(names, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    top = [words[i] for i in order if counts[i] >= min_share * len(names)][:k]
    return top or [words[order[0]]]


PATTERN_MIN_SHARE, PATTERN_MIN_WORDS = 0.03, 3  # a texture is "patterned" with this many colours this common


def is_patterned(colours: np.ndarray) -> bool:
    """Whether PATTERN_MIN_WORDS colour words each cover PATTERN_MIN_SHARE of (N, 3) uint8 colour samples."""
    return len(dominant_colours(colours, min_share=PATTERN_MIN_SHARE, k=PATTERN_MIN_WORDS)) >= PATTERN_MIN_WORDS


def describe(name: str, size_mm: np.ndarray, colours: list[str], patterned: bool) -> tuple[str, str]:
    """(description, misleading description): colour + size / shape words + name, and a wrong version."""
    w, d, h = size_mm
    diameter = float(np.linalg.norm(size_mm))
    size = "small" if diameter < SIZE_WORDS_MM["small"] else "large" if diameter > SIZE_WORDS_MM["large"] else ""
    shape = ("tall" if h > SHAPE_WORD_RATIOS["tall"] * max(w, d) else
             "flat" if h < SHAPE_WORD_RATIOS["flat"] * min(w, d) else "")
    colour = " and ".join(colours)
    desc = " ".join(x for x in (size, colour, "patterned" if patterned else "", shape, name.lower()) if x)
    # misleading: same name, the opposite size and colours the object does not have
    digest = int(hashlib.md5(name.encode()).hexdigest(), 16)
    wrong = [c for c in COLOUR_WORDS if c not in colours and not ({c, *colours} <= {"white", "grey", "beige"})]
    wrong_colour = wrong[digest % len(wrong)]
    wrong_size = "large" if size != "large" else "small"
    wrong_shape = "flat" if shape == "tall" else "tall" if shape == "flat" else ""
    return desc, " ".join(x for x in (wrong_size, wrong_colour, wrong_shape, name.lower()) if x)
