"""One RGB-D view (image, depth, intrinsics) and loading a user's own files into it."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oryon.data.images import read_depth, read_rgb
from oryon.errors import OryonInputError, warn
from oryon.geometry import check_K, make_K


@dataclass
class View:
    """An RGB-D view.

    rgb: (H, W, 3) uint8; depth: (H, W) float32 in mm, 0 = missing; K: (3, 3) float64.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """(H, W)."""
        return self.rgb.shape[0], self.rgb.shape[1]

    def validate(self, name: str = "view") -> "View":
        """Check shapes, intrinsics and depth; raise OryonInputError with a one-line reason."""
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise OryonInputError(f"{name}: RGB must be (H, W, 3) uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if min(self.rgb.shape[:2]) < MIN_IMAGE_PX:
            raise OryonInputError(f"{name}: image is {self.rgb.shape[1]}x{self.rgb.shape[0]} px, "
                                  f"at least {MIN_IMAGE_PX}x{MIN_IMAGE_PX} is needed")
        if self.depth.ndim != 2:
            raise OryonInputError(f"{name}: depth must be a single-channel (H, W) image, got shape {self.depth.shape}")
        if self.depth.shape != self.rgb.shape[:2]:
            raise OryonInputError(
                f"{name}: depth size {self.depth.shape[1]}x{self.depth.shape[0]} does not match "
                f"RGB size {self.rgb.shape[1]}x{self.rgb.shape[0]}")
        try:
            self.K = check_K(self.K)
        except OryonInputError as e:
            raise OryonInputError(f"{name}: {e}") from None
        depth = self.depth
        if not np.all(np.isfinite(depth)):
            raise OryonInputError(f"{name}: depth contains NaN or infinite values")
        if (depth < 0).any():
            raise OryonInputError(f"{name}: depth contains negative values")
        if not (depth > 0).any():
            raise OryonInputError(f"{name}: depth is empty (no valid pixel)")
        return self


MIN_IMAGE_PX = 32  # below this the encoders see less than one feature cell
MAX_TEXT_BYTES = 1 << 20  # an intrinsics file is a few hundred bytes
PLAUSIBLE_DEPTH_MM = (100.0, 5000.0)  # median depth of an RGB-D view of a tabletop object
_UNIT_MIXUPS = (0.1, 10.0, 1000.0, 0.001, 0.01, 100.0)  # 0.1 mm (BOP) vs mm, m vs mm, cm vs mm


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _flatten(obj, depth: int = 0) -> list | None:
    """Nested lists of up to 3 levels -> flat list; None for anything else."""
    if _is_number(obj):
        return [obj]
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if not isinstance(obj, (list, tuple)) or depth > 2 or len(obj) > 16:
        return None
    out = []
    for item in obj:
        sub = _flatten(item, depth + 1)
        if sub is None:
            return None
        out += sub
    return out


def depth_unit_hint(depth_mm: np.ndarray, scale: float | None = None, option: str | None = None) -> str | None:
    """None when the median valid depth (mm) is plausible for a tabletop view, else a sentence saying
    so and naming the depth scale that would make it plausible (`scale`: the one used; `option`: the
    flag that sets it)."""
    valid = depth_mm[depth_mm > 0]
    if valid.size == 0:
        return None
    med = float(np.median(valid))
    if PLAUSIBLE_DEPTH_MM[0] <= med <= PLAUSIBLE_DEPTH_MM[1]:
        return None
    factor = min(_UNIT_MIXUPS, key=lambda f: abs(np.log(med * f / 1000.0)))
    text = f"median depth {med:.4g} mm ({med / 1000:.3g} m) is implausible for a view of an object"
    if scale is None:
        return text + f": is the depth in another unit (x{factor:g} gives {med * factor:.4g} mm)?"
    return text + (f" with depth scale {scale:g}; the likely scale is {scale * factor:g}"
                   + (f" ({option} {scale * factor:g})" if option else ""))


def intrinsics_size_hint(K: np.ndarray, size_hw: tuple[int, int]) -> str | None:
    """None when K fits an image of (H, W) pixels, else why it looks made for another image size."""
    H, W = size_hw
    cx, cy, fx = K[0, 2], K[1, 2], K[0, 0]
    if not (0.2 * W <= cx <= 0.8 * W and 0.2 * H <= cy <= 0.8 * H):
        return (f"principal point ({cx:.1f}, {cy:.1f}) is far from the centre of the {W}x{H} image: "
                "are the intrinsics for another resolution?")
    if not 0.2 * W <= fx <= 20 * W:
        return f"focal length {fx:.1f} px is implausible for a {W} px wide image (field of view outside 3-136 deg)"
    return None


def parse_intrinsics(obj) -> tuple[np.ndarray, float | None]:
    """Intrinsics in the usual forms -> ((3, 3) K, depth_scale or None).

    Accepted: a 3x3 nested list or 9 numbers; {"K"/"cam_K"/"camera_matrix": ...};
    {"fx", "fy", "cx", "cy"}; a BOP scene_camera entry {"cam_K": [9], "depth_scale": s};
    a whole scene_camera.json with exactly one image.
    """
    depth_scale = None
    if isinstance(obj, dict):
        if "depth_scale" in obj:
            if not _is_number(obj["depth_scale"]):
                raise OryonInputError(f"depth_scale must be a number, got {str(obj['depth_scale'])[:40]!r}")
            depth_scale = float(obj["depth_scale"])
        if all(k in obj for k in ("fx", "fy", "cx", "cy")):
            values = [obj[k] for k in ("fx", "fy", "cx", "cy")]
            if not all(_is_number(v) for v in values):
                raise OryonInputError("intrinsics fx/fy/cx/cy must be numbers")
            return check_K(make_K(*(float(v) for v in values))), depth_scale
        for key in ("cam_K", "K", "camera_matrix", "intrinsics"):
            if key in obj:
                return parse_intrinsics(obj[key])[0], depth_scale
        if obj and all(isinstance(v, dict) for v in obj.values()):
            if len(obj) == 1:
                return parse_intrinsics(next(iter(obj.values())))
            raise OryonInputError(f"this looks like a scene_camera.json with {len(obj)} images: "
                                  "give the entry of one image (e.g. {\"cam_K\": [...], \"depth_scale\": 0.1})")
        raise OryonInputError(f"intrinsics JSON has none of fx/fy/cx/cy, cam_K or K (keys: {sorted(obj)[:6]})")
    flat = _flatten(obj)
    if flat is None or not all(_is_number(v) for v in flat):
        raise OryonInputError("intrinsics must be numbers")
    K = np.asarray(flat, dtype=np.float64)
    if K.size != 9:
        raise OryonInputError(f"intrinsics must have 9 values (3x3), got {K.size}")
    return check_K(K.reshape(3, 3)), depth_scale


def load_intrinsics(path: str | Path) -> tuple[np.ndarray, float | None]:
    """Read intrinsics from a JSON file (see parse_intrinsics) or a text file with a 3x3 matrix."""
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"intrinsics file not found: {path}")
    if path.stat().st_size > MAX_TEXT_BYTES:
        raise OryonInputError(f"intrinsics file is {path.stat().st_size} bytes, far too big for a camera: {path}")
    try:
        text = path.read_text().strip()
    except UnicodeDecodeError:
        raise OryonInputError(f"intrinsics file is not text (JSON or numbers): {path}") from None
    if not text:
        raise OryonInputError(f"intrinsics file is empty: {path}")
    try:
        obj = json.loads(text)
    except RecursionError:
        raise OryonInputError(f"intrinsics JSON is nested too deeply: {path}") from None
    except json.JSONDecodeError:
        try:
            obj = np.array([float(x) for x in text.replace(",", " ").split()])
        except ValueError:
            raise OryonInputError(f"intrinsics file is neither JSON nor a 3x3 matrix of numbers: {path}") from None
    try:
        return parse_intrinsics(obj)
    except OryonInputError as e:
        raise OryonInputError(f"{path}: {e}") from None


def load_view(rgb_path: str | Path, depth_path: str | Path, intrinsics_path: str | Path,
              depth_scale: float | None = None, name: str = "view") -> View:
    """Load and validate a user's RGB-D view. Depth scale (PNG value -> mm) comes from the argument,
    else from the intrinsics file, else 1.0 (depth PNG in mm)."""
    for p, what in ((rgb_path, "RGB image"), (depth_path, "depth image")):
        if not Path(p).is_file():
            raise OryonInputError(f"{name}: {what} not found: {p}")
    K, file_scale = load_intrinsics(intrinsics_path)
    scale = depth_scale if depth_scale is not None else (file_scale if file_scale is not None else 1.0)
    if not (np.isfinite(scale) and scale > 0):
        raise OryonInputError(f"{name}: depth scale must be positive, got {scale}")
    view = View(read_rgb(rgb_path), read_depth(depth_path, scale), K).validate(name)
    for hint in (depth_unit_hint(view.depth, scale, f"--{name}-depth-scale"), intrinsics_size_hint(view.K, view.size)):
        if hint:
            warn(f"{name}: {hint}")
    return view
