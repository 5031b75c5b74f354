"""Image files and image-sized arrays: RGB, depth (uint16 PNG x scale = mm) and masks, read and
written atomically; resizing a mask onto a feature grid. The lowest layer: BOP datasets, user views,
the pipeline and training all read images through here."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from oryon.errors import OryonInputError
from oryon.io import atomic_write


def write_image_atomic(path: str | Path, image: np.ndarray) -> None:
    """Write a PNG/JPG; RGB (H, W, 3) uint8 is converted to OpenCV's BGR order."""
    path = Path(path)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)

    def write(tmp):
        if not cv2.imwrite(tmp, image):
            raise OSError(f"could not write {path}")
    atomic_write(path, write)


def _imread(path: str | Path) -> np.ndarray | None:
    """cv2.imread that answers None for any unreadable file (OpenCV raises on some damaged ones)."""
    try:
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        return None


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; gray images are repeated to three channels."""
    img = _imread(path)
    if img is None:
        raise OryonInputError(f"cannot read image: {path}")
    if img.dtype == np.uint16:
        img = (img / 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise OryonInputError(f"RGB image must have 8 or 16 bits per channel, got {img.dtype}: {path}")
    if img.ndim == 3 and img.shape[2] not in (3, 4):
        raise OryonInputError(f"RGB image must have 1, 3 or 4 channels, got {img.shape[2]}: {path}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[:, :, :3]
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth(path: str | Path, depth_scale: float = 1.0) -> np.ndarray:
    """(H, W) float32 depth in mm from a uint16 PNG (value x depth_scale = mm); 0 = missing."""
    d = _imread(path)
    if d is None:
        raise OryonInputError(f"cannot read depth image: {path}")
    if d.ndim != 2:
        raise OryonInputError(f"depth image must be single-channel, got shape {d.shape}: {path}")
    if d.dtype.kind == "f":
        raise OryonInputError(f"depth image is floating point: store it as a uint16 PNG with a depth scale: {path}")
    if d.dtype.itemsize == 1:  # 256 levels cannot hold a depth map: an 8-bit visualisation was saved
        raise OryonInputError(f"depth image is 8-bit (a preview, not depth): give the 16-bit depth PNG: {path}")
    return d.astype(np.float32) * float(depth_scale)


def write_depth(path: str | Path, depth_mm: np.ndarray, depth_scale: float = 0.1) -> None:
    """Store depth (mm) as uint16 PNG with value = depth / depth_scale (0.1 -> 0.1 mm steps, max 6.5 m)."""
    q = np.round(np.nan_to_num(depth_mm, nan=0.0) / depth_scale)
    write_image_atomic(path, np.clip(q, 0, 65535).astype(np.uint16))


def read_mask(path: str | Path) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise OryonInputError(f"cannot read mask: {path}")
    return m > 127


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    write_image_atomic(path, mask.astype(np.uint8) * 255)


def resize_mask(mask: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """Resize a bool mask to (h, w): a cell is on when at least half of it is covered."""
    m = cv2.resize(mask.astype(np.float32), (size_hw[1], size_hw[0]), interpolation=cv2.INTER_AREA)
    return m >= 0.5
