"""Pictures of Oryon's inputs and results: mask overlays, match lines, pose projections, contact sheets.

Every drawing function takes RGB `(H, W, 3)` uint8 images, never modifies its inputs and returns a new
RGB `(H, W, 3)` uint8 image. Colours are RGB tuples. Pixels are `(u, v)` = (column, row), points in mm in
an OpenCV camera frame (see docs/DESIGN.md). Only numpy and OpenCV are used (no renderer, no GUI).
"""
from __future__ import annotations

import math
import unicodedata
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from oryon.errors import OryonInputError
from oryon.geometry import check_K, make_T, project, transform_points
from oryon.io import write_bytes_atomic

INLIER_COLOR = (0, 220, 0)
OUTLIER_COLOR = (230, 30, 30)
MASK_A_COLOR = (0, 200, 255)
MASK_Q_COLOR = (255, 200, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_SUBPIXEL_BITS = 4  # cv2 drawing "shift": float pixels drawn with 1/16 px precision
_NEAR_MM = 1e-3  # points closer than this to the camera plane are not drawn


# ----------------------------------------------------------------------------- input checks


def _check_rgb(rgb: np.ndarray, name: str = "image") -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise OryonInputError(f"{name} must be an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise OryonInputError(f"{name} is empty: {rgb.shape}")
    return rgb


def _check_mask(mask: np.ndarray, shape: tuple[int, int], name: str = "mask") -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != tuple(shape):
        raise OryonInputError(f"{name} must have the image size {tuple(shape)}, got {mask.shape}")
    return mask.astype(bool)


def _check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise OryonInputError(f"{name} must be (N, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise OryonInputError(f"{name} contain NaN or infinite values")
    return points


def _check_T(T: np.ndarray, name: str = "pose") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise OryonInputError(f"{name} must be a finite (4, 4) matrix, got shape {T.shape}")
    return T


def _check_uv(uv: np.ndarray, name: str) -> np.ndarray:
    uv = np.asarray(uv, dtype=np.float64)
    if uv.size == 0:
        uv = uv.reshape(0, 2)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise OryonInputError(f"{name} must be (M, 2) pixel coordinates (u, v), got {uv.shape}")
    if not np.all(np.isfinite(uv)):
        raise OryonInputError(f"{name} contain NaN or infinite values")
    return uv


def _color(color: Sequence[int]) -> tuple[int, int, int]:
    c = np.asarray(color).reshape(-1)
    if c.size != 3:
        raise OryonInputError(f"a colour must have 3 values (R, G, B), got {c.size}")
    return tuple(int(x) for x in np.clip(np.round(c), 0, 255))


def _fixed(uv: np.ndarray) -> tuple[int, int]:
    """Float (u, v) -> cv2 fixed-point integer point for drawing with `shift=_SUBPIXEL_BITS`."""
    big = 1 << 20  # keep far-away projections inside int32 after the shift
    u, v = np.clip(np.round(np.asarray(uv) * (1 << _SUBPIXEL_BITS)), -big, big)
    return int(u), int(v)


# ----------------------------------------------------------------------------- masks and text


def _contours(mask: np.ndarray) -> list[np.ndarray]:
    # CHAIN_APPROX_NONE: consecutive points are 8-neighbours, so the drawn contour stays on mask pixels
    found, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    return list(found)


def overlay_mask(rgb: np.ndarray, mask: np.ndarray, color: Sequence[int] = (0, 255, 0), alpha: float = 0.5,
                 contour: bool = True) -> np.ndarray:
    """Tint the masked pixels with `color` (blend weight `alpha`) and outline them.

    rgb: (H, W, 3) uint8; mask: (H, W) bool. Only masked pixels change (the contour lies on the mask's
    border pixels). Returns (H, W, 3) uint8.
    """
    rgb = _check_rgb(rgb)
    mask = _check_mask(mask, rgb.shape[:2])
    if not 0.0 <= alpha <= 1.0:
        raise OryonInputError(f"alpha must be in [0, 1], got {alpha}")
    c = _color(color)
    out = rgb.copy()
    blended = (1.0 - alpha) * rgb[mask].astype(np.float64) + alpha * np.asarray(c, np.float64)
    out[mask] = np.round(blended).astype(np.uint8)
    if contour and mask.any():
        cv2.drawContours(out, _contours(mask), -1, c, thickness=1, lineType=cv2.LINE_8)
    return out


def _ascii(text: str) -> str:
    # Hershey fonts only have ASCII glyphs: drop accents, replace the rest
    text = unicodedata.normalize("NFKD", str(text))
    return "".join(ch if 32 <= ord(ch) < 127 else ("" if unicodedata.combining(ch) else "?") for ch in text)


def _font_scale(width: int) -> float:
    return float(np.clip(width / 1100.0, 0.45, 1.0))


def _wrap(text: str, width: int, scale: float, thickness: int) -> list[str]:
    """Greedy word wrap of one line of text to `width` pixels."""
    words, lines, cur = _ascii(text).split(" "), [], ""
    for word in words:
        trial = word if not cur else cur + " " + word
        if cur and cv2.getTextSize(trial, _FONT, scale, thickness)[0][0] > width:
            lines.append(cur)
            cur = word
        else:
            cur = trial
    lines.append(cur)
    return lines


def _text_block(lines: Sequence[str], width: int, scale: float, bold_first: bool = False,
                bg: tuple[int, int, int] = (255, 255, 255), fg: tuple[int, int, int] = (20, 20, 20),
                max_rows: int | None = None) -> np.ndarray:
    """Render wrapped text lines on a plain (h, width, 3) strip."""
    pad = max(4, int(round(8 * scale)))
    rows: list[tuple[str, int]] = []
    for i, line in enumerate(lines):
        thick = 2 if (bold_first and i == 0) else 1
        rows += [(r, thick) for r in _wrap(line, width - 2 * pad, scale, thick)]
    if max_rows is not None and len(rows) > max_rows:
        rows = rows[:max_rows]
        rows[-1] = (rows[-1][0][: max(0, len(rows[-1][0]) - 3)] + "...", rows[-1][1])
    (_, th), base = cv2.getTextSize("Ag", _FONT, scale, 2)
    step = th + base + pad // 2
    strip = np.empty((pad + step * len(rows) + pad // 2, width, 3), np.uint8)
    strip[:] = bg
    for i, (row, thick) in enumerate(rows):
        cv2.putText(strip, row, (pad, pad + th + i * step), _FONT, scale, fg, thick, cv2.LINE_AA)
    return strip


def _label(img: np.ndarray, text: str) -> np.ndarray:
    """Write `text` in the top-left corner on a dark box (in place on a copy owned by the caller)."""
    scale = _font_scale(img.shape[1] * 2)
    text = _ascii(text)
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, 1)
    pad = 4
    x1, y1 = min(img.shape[1], tw + 2 * pad), min(img.shape[0], th + base + 2 * pad)
    img[:y1, :x1] = (0.35 * img[:y1, :x1]).astype(np.uint8)
    cv2.putText(img, text, (pad, pad + th), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _pad_to(img: np.ndarray, height: int, width: int, value: int = 0) -> np.ndarray:
    out = np.full((height, width, 3), value, np.uint8)
    out[: img.shape[0], : img.shape[1]] = img
    return out


def _stack_rows(rows: Sequence[np.ndarray], gap: int = 6, value: int = 255) -> np.ndarray:
    width = max(r.shape[1] for r in rows)
    parts = []
    for i, r in enumerate(rows):
        if i:
            parts.append(np.full((gap, width, 3), value, np.uint8))
        x0 = (width - r.shape[1]) // 2  # centre narrower rows
        row = np.full((r.shape[0], width, 3), value, np.uint8)
        row[:, x0: x0 + r.shape[1]] = r
        parts.append(row)
    return np.concatenate(parts, axis=0)


def side_by_side(images: Sequence[np.ndarray], gap: int = 0, value: int = 255) -> np.ndarray:
    """RGB images of any sizes in one row, top-aligned; shorter ones are padded with black below and
    `gap` columns of `value` separate them. Returns (max H, sum W + gaps, 3) uint8."""
    height = max(im.shape[0] for im in images)
    parts = []
    for i, im in enumerate(images):
        if i and gap:
            parts.append(np.full((height, gap, 3), value, np.uint8))
        parts.append(_pad_to(im, height, im.shape[1]))
    return np.concatenate(parts, axis=1)


# ----------------------------------------------------------------------------- matches


def subsample_indices(n: int, max_count: int) -> np.ndarray:
    """Deterministic, evenly spread subset of range(n) with at most `max_count` indices."""
    if max_count < 0:
        raise OryonInputError(f"max_lines must be >= 0, got {max_count}")
    if n <= max_count:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, max_count)).astype(np.int64))


def draw_matches(rgb_a: np.ndarray, rgb_q: np.ndarray, uv_a: np.ndarray, uv_q: np.ndarray,
                 inliers: np.ndarray | None = None, max_lines: int = 100, mask_a: np.ndarray | None = None,
                 mask_q: np.ndarray | None = None, thickness: int = 1) -> np.ndarray:
    """Anchor and query side by side with a line per match.

    rgb_a: (Ha, Wa, 3), rgb_q: (Hq, Wq, 3) uint8; uv_a, uv_q: (M, 2) pixels (u, v); inliers: (M,) bool
    (None: every match is drawn as an inlier). Inliers are green, outliers red (drawn below the inliers);
    at most `max_lines` evenly spread matches are drawn. Optional masks are outlined.
    Returns (max(Ha, Hq), Wa + Wq, 3) uint8; the query is shifted right by Wa, padding is black.
    """
    rgb_a, rgb_q = _check_rgb(rgb_a, "anchor image"), _check_rgb(rgb_q, "query image")
    uv_a, uv_q = _check_uv(uv_a, "anchor pixels"), _check_uv(uv_q, "query pixels")
    if len(uv_a) != len(uv_q):
        raise OryonInputError(f"anchor and query pixels differ in number: {len(uv_a)} vs {len(uv_q)}")
    inl = np.ones(len(uv_a), bool) if inliers is None else np.asarray(inliers).astype(bool).reshape(-1)
    if len(inl) != len(uv_a):
        raise OryonInputError(f"inliers must have one flag per match ({len(uv_a)}), got {len(inl)}")
    a, q = rgb_a.copy(), rgb_q.copy()
    for img, mask, color, name in ((a, mask_a, MASK_A_COLOR, "anchor mask"), (q, mask_q, MASK_Q_COLOR, "query mask")):
        if mask is not None:
            m = _check_mask(mask, img.shape[:2], name)
            cv2.drawContours(img, _contours(m), -1, color, thickness=max(1, thickness + 1), lineType=cv2.LINE_AA)
    canvas = side_by_side([a, q])
    offset = np.array([rgb_a.shape[1], 0.0])
    keep = subsample_indices(len(uv_a), max_lines)
    radius = (thickness + 1) << _SUBPIXEL_BITS
    for flag in (False, True):  # outliers first so inliers stay visible on top
        color = INLIER_COLOR if flag else OUTLIER_COLOR
        for i in keep[inl[keep] == flag]:
            p, r = _fixed(uv_a[i]), _fixed(uv_q[i] + offset)
            cv2.line(canvas, p, r, color, thickness, cv2.LINE_AA, _SUBPIXEL_BITS)
            cv2.circle(canvas, p, radius, color, -1, cv2.LINE_AA, _SUBPIXEL_BITS)
            cv2.circle(canvas, r, radius, color, -1, cv2.LINE_AA, _SUBPIXEL_BITS)
    return canvas


# ----------------------------------------------------------------------------- points and poses


def _disk_offsets(radius: int) -> np.ndarray:
    """(D, 2) integer (du, dv) offsets of a filled disk of `radius` pixels (radius 0: one pixel)."""
    if radius < 0:
        raise OryonInputError(f"radius must be >= 0, got {radius}")
    r = int(radius)
    dv, du = np.mgrid[-r: r + 1, -r: r + 1]
    inside = du ** 2 + dv ** 2 <= r * r + r  # "+ r" gives rounder small disks (radius 1 -> full 3x3)
    return np.stack([du[inside], dv[inside]], axis=1)


def _splat(points_cam: np.ndarray, K: np.ndarray, size: tuple[int, int], radius: int
           ) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffered disk splats of camera points.

    Returns the flat pixel indices (P,) covered by the nearest point and that point's index (P,).
    """
    H, W = size
    front = np.nonzero(points_cam[:, 2] > _NEAR_MM)[0]
    if len(front) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    uv = np.round(project(points_cam[front], K)).astype(np.int64)
    offsets = _disk_offsets(radius)
    pix = uv[:, None, :] + offsets[None]  # (N, D, 2)
    owner = np.broadcast_to(front[:, None], pix.shape[:2]).reshape(-1)
    dist = np.broadcast_to((offsets ** 2).sum(1)[None], pix.shape[:2]).reshape(-1)
    pix = pix.reshape(-1, 2)
    ok = (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
    flat, owner, dist = pix[ok, 1] * W + pix[ok, 0], owner[ok], dist[ok]
    # z-buffer: sort by pixel, then depth; equal depths go to the splat centred nearest the pixel, then
    # to the smaller (y, x) so the result does not depend on the order of the points
    p = points_cam[owner]
    order = np.lexsort((p[:, 0], p[:, 1], dist, p[:, 2], flat))
    flat, owner = flat[order], owner[order]
    first = np.ones(len(flat), bool)
    first[1:] = flat[1:] != flat[:-1]
    return flat[first], owner[first]


def draw_projected_points(rgb_q: np.ndarray, points_q: np.ndarray, K_q: np.ndarray,
                          color: Sequence[int] | np.ndarray = (255, 0, 255), radius: int = 1) -> np.ndarray:
    """Draw 3D points given in the camera frame at their projections K @ p.

    rgb_q: (H, W, 3) uint8; points_q: (N, 3) mm in the camera frame (e.g. anchor object points moved
    by T_aq); color: one RGB colour or (N, 3) per-point colours; radius: disk radius in pixels.
    Points behind the camera or outside the image are skipped; nearer points cover farther ones.
    """
    rgb_q = _check_rgb(rgb_q, "query image")
    points_q = _check_points(points_q)
    K_q = check_K(K_q)
    colors = np.asarray(color)
    if colors.ndim == 2:
        if colors.shape != (len(points_q), 3):
            raise OryonInputError(f"per-point colours must be (N, 3) = ({len(points_q)}, 3), got {colors.shape}")
        colors = np.clip(np.round(colors), 0, 255).astype(np.uint8)
    else:
        colors = np.tile(np.asarray(_color(color), np.uint8), (len(points_q), 1))
    out = rgb_q.copy()
    flat, owner = _splat(points_q, K_q, rgb_q.shape[:2], radius)
    out.reshape(-1, 3)[flat] = colors[owner]
    return out


def draw_pose_axes(rgb: np.ndarray, T: np.ndarray, K: np.ndarray, length_mm: float, thickness: int = 2
                   ) -> np.ndarray:
    """Draw the coordinate frame of pose T (object/model -> camera): x red, y green, z blue.

    rgb: (H, W, 3) uint8; T: (4, 4); K: (3, 3); length_mm: axis length in mm. Axes with an end behind
    the camera are skipped; farther axes are drawn first.
    """
    rgb = _check_rgb(rgb)
    T = _check_T(T)
    K = check_K(K)
    if not length_mm > 0:
        raise OryonInputError(f"axis length must be positive, got {length_mm}")
    ends = transform_points(T, np.vstack([np.zeros(3), length_mm * np.eye(3)]))  # origin, x, y, z
    out = rgb.copy()
    if ends[0, 2] <= _NEAR_MM:
        return out
    uv = project(ends, K)
    colors = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
    for axis in np.argsort(-ends[1:, 2]):
        if ends[axis + 1, 2] > _NEAR_MM:
            cv2.line(out, _fixed(uv[0]), _fixed(uv[axis + 1]), colors[axis], thickness, cv2.LINE_AA,
                     _SUBPIXEL_BITS)
    return out


def coordinate_colors(points_model: np.ndarray) -> np.ndarray:
    """NOCS-style colours: (N, 3) points -> (N, 3) uint8 with RGB = (p - min) / (max - min) per axis."""
    points_model = _check_points(points_model, "model points")
    if len(points_model) == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = points_model.min(0), points_model.max(0)
    unit = (points_model - lo) / np.maximum(hi - lo, 1e-9)
    return np.round(255.0 * unit).astype(np.uint8)


def render_coordinates(points_model: np.ndarray, T_m2c: np.ndarray, K: np.ndarray, size: tuple[int, int],
                       point_radius: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Render a point-sampled model coloured by its normalised 3D coordinates, as in the paper's figures.

    points_model: (N, 3) mm, dense surface samples; T_m2c: (4, 4); K: (3, 3); size: (H, W).
    Each point is splatted to a disk of `point_radius` px; the nearest point wins each pixel (z-buffer).
    Returns (rgb_layer (H, W, 3) uint8, black outside, mask (H, W) bool of covered pixels).
    """
    points_model = _check_points(points_model, "model points")
    T_m2c, K = _check_T(T_m2c), check_K(K)
    H, W = (int(s) for s in size)
    if H <= 0 or W <= 0:
        raise OryonInputError(f"size must be positive (H, W), got {size}")
    layer = np.zeros((H, W, 3), np.uint8)
    mask = np.zeros((H, W), bool)
    if len(points_model) == 0:
        return layer, mask
    flat, owner = _splat(transform_points(T_m2c, points_model), K, (H, W), point_radius)
    layer.reshape(-1, 3)[flat] = coordinate_colors(points_model)[owner]
    mask.reshape(-1)[flat] = True
    return layer, mask


def overlay_coordinates(rgb: np.ndarray, points_model: np.ndarray, T_m2c: np.ndarray, K: np.ndarray,
                        alpha: float = 0.7, point_radius: int = 2) -> np.ndarray:
    """Blend `render_coordinates` over an image (weight `alpha` on covered pixels). Returns (H, W, 3) uint8."""
    rgb = _check_rgb(rgb)
    if not 0.0 <= alpha <= 1.0:
        raise OryonInputError(f"alpha must be in [0, 1], got {alpha}")
    layer, mask = render_coordinates(points_model, T_m2c, K, rgb.shape[:2], point_radius)
    out = rgb.copy()
    out[mask] = np.round((1 - alpha) * rgb[mask] + alpha * layer[mask].astype(np.float64)).astype(np.uint8)
    return out


# ----------------------------------------------------------------------------- summary figures


def _dim(rgb: np.ndarray, factor: float = 0.6) -> np.ndarray:
    # darker backgrounds let thin coloured lines and points stand out
    return (factor * rgb).astype(np.uint8)


def _pose_view(query_rgb: np.ndarray, points: np.ndarray, T: np.ndarray | None, K_q: np.ndarray, label: str,
               radius: int, mask_q: np.ndarray | None) -> np.ndarray:
    """Anchor object points moved by T over a dimmed query (query mask outlined), with the object's axes
    at the points' centroid."""
    dim = _dim(query_rgb)
    if mask_q is not None:
        cv2.drawContours(dim, _contours(mask_q), -1, MASK_Q_COLOR, thickness=1, lineType=cv2.LINE_AA)
    if T is None:
        return _label(dim, f"{label}: no pose")
    T = _check_T(T, f"{label} pose")
    out = overlay_coordinates(dim, points, T, K_q, alpha=0.85, point_radius=radius)
    if len(points):
        extent = float(np.linalg.norm(points.max(0) - points.min(0)))
        frame = T @ make_T(np.eye(3), points.mean(0))  # anchor-camera axes, centred on the object
        out = draw_pose_axes(out, frame, K_q, max(0.35 * extent, 1.0), thickness=2)
    return _label(out, label)


def pose_panel(anchor_rgb: np.ndarray, query_rgb: np.ndarray, mask_a: np.ndarray | None,
               mask_q: np.ndarray | None, uv_a: np.ndarray, uv_q: np.ndarray, inliers: np.ndarray | None,
               points_anchor_cam: np.ndarray, T_aq: np.ndarray | None, K_q: np.ndarray, prompt: str,
               title_lines: Sequence[str] = (), T_aq_gt: np.ndarray | None = None, max_lines: int = 100,
               point_radius: int = 2) -> np.ndarray:
    """One summary figure of an estimate.

    Header: the prompt and `title_lines` (e.g. pose error, confidence). Row 1: masks over anchor and query.
    Row 2: match lines (inliers green, outliers red) on dimmed images. Row 3: the anchor's object points
    `points_anchor_cam` (N, 3, mm, anchor camera) moved by T_aq (4, 4; None = failed) and projected into the
    query with K_q, coloured by their normalised coordinates, with the query mask outlined and the object's
    axes (anchor-camera axes at the points' centroid); beside it the same with T_aq_gt when given.
    Returns (H, W, 3) uint8.
    """
    anchor_rgb, query_rgb = _check_rgb(anchor_rgb, "anchor image"), _check_rgb(query_rgb, "query image")
    points = _check_points(points_anchor_cam, "anchor object points")
    K_q = check_K(K_q)
    a, q = anchor_rgb, query_rgb
    if mask_a is not None:
        mask_a = _check_mask(mask_a, a.shape[:2], "anchor mask")
        a = overlay_mask(a, mask_a, MASK_A_COLOR, 0.5)
    if mask_q is not None:
        mask_q = _check_mask(mask_q, q.shape[:2], "query mask")
        q = overlay_mask(q, mask_q, MASK_Q_COLOR, 0.5)
    n_in = len(uv_a) if inliers is None else int(np.count_nonzero(inliers))
    masks_row = side_by_side([_label(a.copy(), "anchor A + mask"), _label(q.copy(), "query Q + mask")], gap=4)
    matches = draw_matches(_dim(anchor_rgb), _dim(query_rgb), uv_a, uv_q, inliers, max_lines, mask_a, mask_q)
    shown = min(len(uv_a), max_lines)
    matches = _label(matches, f"matches: {n_in} inliers / {len(uv_a)}" + (f" ({shown} drawn)" if shown < len(uv_a) else ""))
    poses = [_pose_view(query_rgb, points, T_aq, K_q, "estimate T_aq", point_radius, mask_q)]
    if T_aq_gt is not None:
        poses.append(_pose_view(query_rgb, points, T_aq_gt, K_q, "ground truth", point_radius, mask_q))
    pose_row = side_by_side(poses, gap=4)
    width = max(masks_row.shape[1], matches.shape[1], pose_row.shape[1])
    header = _text_block([f'prompt: "{prompt}"', *title_lines], width, _font_scale(width), bold_first=True)
    return _stack_rows([header, masks_row, matches, pose_row])


def _as_rgb(image: np.ndarray, name: str) -> np.ndarray:
    """RGB uint8 as is; (H, W) bool or uint8 (masks, grey images) as grey RGB."""
    image = np.asarray(image)
    if image.ndim == 2 and image.dtype in (np.bool_, np.uint8) and image.size:
        grey = image.astype(np.uint8) * 255 if image.dtype == np.bool_ else image
        return np.repeat(grey[:, :, None], 3, axis=2)
    return _check_rgb(image, name)


def contact_sheet(images: Sequence[np.ndarray], captions: Sequence[str] | None = None, columns: int = 4,
                  thumb_width: int = 320, caption_rows: int = 2) -> np.ndarray:
    """A grid of thumbnails with a caption under each.

    images: RGB (H, W, 3) uint8, or (H, W) bool / uint8 shown in grey; captions: one per image (or None).
    Thumbnails are `thumb_width` wide (aspect kept); cells are separated by a 4 px white gap, and captions
    are wrapped to at most `caption_rows` lines. The sheet is min(columns, n) cells wide:
    width = c * thumb_width + (c + 1) * 4. Returns (H, W, 3) uint8.
    """
    if len(images) == 0:
        raise OryonInputError("contact sheet needs at least one image")
    if captions is not None and len(captions) != len(images):
        raise OryonInputError(f"{len(images)} images but {len(captions)} captions")
    if columns < 1 or thumb_width < 8:
        raise OryonInputError(f"columns must be >= 1 and thumb_width >= 8, got {columns}, {thumb_width}")
    thumbs = []
    for i, im in enumerate(images):
        im = _as_rgb(im, f"image {i}")
        h = max(1, int(round(im.shape[0] * thumb_width / im.shape[1])))
        interp = cv2.INTER_AREA if thumb_width < im.shape[1] else cv2.INTER_LINEAR
        thumbs.append(cv2.resize(im, (thumb_width, h), interpolation=interp))
    scale = _font_scale(2 * thumb_width)
    if captions is not None:
        texts = [_text_block([c], thumb_width, scale, max_rows=caption_rows) for c in captions]
        cap_h = max(t.shape[0] for t in texts)
        thumbs = [np.concatenate([t, _pad_to(c, cap_h, thumb_width, 255)], 0) for t, c in zip(thumbs, texts)]
    cols = min(columns, len(thumbs))
    gap = 4
    rows = []
    for r in range(math.ceil(len(thumbs) / cols)):
        cells = thumbs[r * cols: (r + 1) * cols]
        cell_h = max(c.shape[0] for c in cells)
        row = np.full((cell_h + gap, cols * (thumb_width + gap) + gap, 3), 255, np.uint8)
        for j, c in enumerate(cells):
            x = gap + j * (thumb_width + gap)
            row[gap: gap + c.shape[0], x: x + thumb_width] = c
        rows.append(row)
    rows.append(np.full((gap, rows[0].shape[1], 3), 255, np.uint8))
    return np.concatenate(rows, axis=0)


def save_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB (H, W, 3) uint8 image (or (H, W) grey) as PNG atomically (temp file + os.replace)."""
    image = np.asarray(image)
    if not (image.ndim == 2 and image.dtype == np.uint8):
        image = cv2.cvtColor(_check_rgb(image), cv2.COLOR_RGB2BGR)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OryonInputError(f"could not encode a PNG for {path}")
    return write_bytes_atomic(path, data.tobytes())


def dataset_preview(dataset_dir: str | Path, split: str, out_png: str | Path, n: int = 8, tile_w: int = 320) -> Path:
    """Contact sheet of a BOP dataset (`oryon preview`): n pairs (anchor | query) with the object's
    visible mask in green and the prompt; without a pair list, n images with every visible mask in
    its own colour."""
    from oryon.data.bop import BopDataset
    from oryon.data.pairs import load_pairs, pairs_path

    ds = BopDataset(dataset_dir, split)
    pp = pairs_path(dataset_dir, split)
    images, captions = [], []
    if pp.is_file():
        for p in load_pairs(pp)[:n]:
            images.append(side_by_side([overlay_mask(ds.rgb(s, i), ds.mask_visib(s, i, g)) for s, i, g in
                                        ((p.scene_a, p.im_a, p.gt_idx_a), (p.scene_q, p.im_q, p.gt_idx_q))]))
            captions.append(f"#{p.pair_id} obj {p.obj_id}: \"{p.prompt}\"  ({p.scene_a}/{p.im_a} -> "
                            f"{p.scene_q}/{p.im_q}, {p.n_matches} GT matches)")
    else:
        palette = np.random.default_rng(0).integers(60, 255, (64, 3))
        for s in ds.scene_ids()[:n]:
            rgb = ds.rgb(s, 0)
            for g, ann in enumerate(ds.gt(s, 0)):
                rgb = overlay_mask(rgb, ds.mask_visib(s, 0, g), palette[ann["obj_id"] % 64], contour=False)
            images.append(rgb)
            captions.append(f"scene {s}: " + ", ".join(ds.object_name(a["obj_id"]) for a in ds.gt(s, 0)))
    if not images:
        raise OryonInputError(f"nothing to preview in {Path(dataset_dir) / split}")
    sheet = contact_sheet(images, captions, columns=1 if pp.is_file() else 2,
                          thumb_width=2 * tile_w if pp.is_file() else tile_w)
    return save_png(out_png, sheet)
