"""One RGB-D view (image, depth, intrinsics) and loading a user's own files into it."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oryon.data.images import read_depth, read_rgb
from oryon.errors import OryonInputError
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


def parse_intrinsics(obj) -> tuple[np.ndarray, float | None]:
    """Intrinsics in the usual forms -> ((3, 3) K, depth_scale or None).

    Accepted: a 3x3 nested list or 9 numbers; {"K"/"cam_K"/"camera_matrix": ...};
    {"fx", "fy", "cx", "cy"}; a BOP scene_camera entry {"cam_K": [9], "depth_scale": s};
    a whole scene_camera.json with exactly one image.
    """
    depth_scale = None
    if isinstance(obj, dict):
        if "depth_scale" in obj:
            try:
                depth_scale = float(obj["depth_scale"])
            except (TypeError, ValueError):
                raise OryonInputError(f"depth_scale must be a number, got {obj['depth_scale']!r}") from None
        if all(k in obj for k in ("fx", "fy", "cx", "cy")):
            try:
                K = make_K(*(float(obj[k]) for k in ("fx", "fy", "cx", "cy")))
            except (TypeError, ValueError):
                raise OryonInputError("intrinsics fx/fy/cx/cy must be numbers") from None
            return check_K(K), depth_scale
        for key in ("cam_K", "K", "camera_matrix", "intrinsics"):
            if key in obj:
                return parse_intrinsics(obj[key])[0], depth_scale
        if obj and all(isinstance(v, dict) for v in obj.values()):
            if len(obj) == 1:
                return parse_intrinsics(next(iter(obj.values())))
            raise OryonInputError(f"this looks like a scene_camera.json with {len(obj)} images: "
                                  "give the entry of one image (e.g. {\"cam_K\": [...], \"depth_scale\": 0.1})")
        raise OryonInputError(f"intrinsics JSON has none of fx/fy/cx/cy, cam_K or K (keys: {sorted(obj)[:6]})")
    try:
        K = np.asarray(obj, dtype=np.float64)
    except (TypeError, ValueError):
        raise OryonInputError("intrinsics must be numbers") from None
    if K.size != 9:
        raise OryonInputError(f"intrinsics must have 9 values (3x3), got {K.size}")
    return check_K(K.reshape(3, 3)), depth_scale


def load_intrinsics(path: str | Path) -> tuple[np.ndarray, float | None]:
    """Read intrinsics from a JSON file (see parse_intrinsics) or a text file with a 3x3 matrix."""
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"intrinsics file not found: {path}")
    try:
        text = path.read_text().strip()
    except UnicodeDecodeError:
        raise OryonInputError(f"intrinsics file is not text (JSON or numbers): {path}") from None
    if not text:
        raise OryonInputError(f"intrinsics file is empty: {path}")
    try:
        obj = json.loads(text)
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
    if not scale > 0:
        raise OryonInputError(f"{name}: depth scale must be positive, got {scale}")
    return View(read_rgb(rgb_path), read_depth(depth_path, scale), K).validate(name)
