"""Depth-aware mask refinement (`mask_refine=depth`, and `joint` below, the default; `--set
mask_refine=none` turns it off): snap a predicted object probability map to the RGB-D segments of the view.

The network's mask often covers only part of an unseen object, or spills onto a neighbour. Depth
knows where objects end: a view is split into segments (the supporting plane found by RANSAC on the
back-projected depth is removed; the rest is cut into 3D connected components of a pixel-grid graph
whose edges break at depth jumps and at concave creases, where an object touches another or the
table), each segment is scored by the network's mean probability, and the object's segments are
kept whole: those whose mean probability reaches `keep_threshold`, and the one that holds most of the
network's own mask unless its mean probability is too low (`holder_threshold`) and others were kept.

`mask_refine=joint` also uses the other view: the object is the same in both, its neighbours mostly
are not. Each view's object hypotheses are paired across the views and each pair is scored by both
mean probabilities, the likeness of their colour histograms (and, off by default, of their 3D sizes)
and the share of each view's probability they cover; the best pair is the object. The hypotheses of a view are its likeliest segments, each with the
touching segments of nearly as high probability (one object cut into several segments, e.g. a mug
and its handle), and the objects that `depth` would keep (its segments clustered in 3D). When
the network puts more probability on a neighbour than on the object in one view, the object's
likeness to what it found in the other view can still pick the right segment. Training-free cues from
the prompt weigh the pairs too: its colour, size and shape words, and what an ImageNet classifier sees
in each hypothesis (class grounding, `oryon.model.grounding`, through a `class_scores` callable: this
module stays free of torch). Where the network misses the object in one view, the best pair's
hypothesis in the other view is also paired with its likest segments there (counterparts), for the
pipeline's pose check to judge.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from oryon.data.descriptions import (COLOUR_CODE, SHAPE_WORD_RATIOS, SIZE_WORDS_MM, colour_codes,
                                    prompt_colour_words, prompt_shape_word, prompt_size_word)
from oryon.data.view import View
from oryon.parallel import map_threads
from oryon.settings import setting, validate_settings

MASK_REFINE_MODES = ("none", "depth", "joint")
NOT_SEGMENTED = -1


@dataclass
class MaskRefineConfig:
    """Settings of the depth-aware refinement (ours; the paper thresholds the network's mask only).

    work_width: the segmentation runs on the view resized to this width (px); the mask comes back at
        full size.
    plane_inlier_mm: a point within this distance of the supporting plane, whose normal is within
        plane_normal_deg of the plane's, belongs to the plane.
    plane_iterations: RANSAC hypotheses for the plane; min_plane_fraction: the best plane is removed only
        when it holds at least this share of the valid depth pixels.
    depth_jump: neighbours whose depths differ by more than this fraction of their depth are cut apart.
    concave_deg: neighbours on a concave crease whose normals differ by more than this are cut apart.
    normal_step_px: normals from depth differences over this many pixels (at work resolution).
    bridge_px: segments are grown from the pixels further than this from every break (px at work
        resolution), so that bridges up to about twice as wide do not join two objects. 1 px normals
        and no bridge margin (chosen on validation against 2 / 1, 1 / 1 and 2 / 0) cut segments along
        the object's true outline: at 320 px a margin of 1 px is 2 px of the full image on every
        side of every break, which thin and small objects cannot spare.
    keep_threshold: segments whose mean probability reaches this are kept.
    holder_threshold: the segment holding most of the network's mask is kept when its mean probability
        reaches this (or when no segment reaches keep_threshold), so that a partial blob grows to its
        whole object, but a blob spilling onto a large neighbour does not take it.
    min_segment_px: segments smaller than this (px at work resolution) are too small to judge: they are
        treated like the plane (the network's mask decides there, near kept segments).
    max_segment_mm: a segment whose 3D bounding box diagonal (camera axes) exceeds this is scene
        structure (floor, wall), not an object: only the network's own mask is kept there. That box
        overstates an object's size (the visible half of a ball 480 mm across spans about 660 mm), so
        the bound sits above the largest objects' diameter (500 mm); 700 was chosen on validation
        against 600 and 850.
    border_px: pixels outside every object segment (plane, missing depth, structure, tiny segments) keep
        the network's mask within this distance (px at work resolution) of the kept segments, e.g. an object's base.
    seed: RANSAC sampling seed (the refinement is deterministic).
    joint_candidates: (joint) the object segments of highest mean probability paired across views.
    joint_min_prob: (joint) a segment with a lower mean probability is no candidate.
    colour_weight, size_weight: (joint) exponents of the colour and size similarities in a pair's score.
    touch_mm, join_ratio: (joint) segments touch where their pixels lie within 2 px and touch_mm (3D);
        a candidate is a segment with the segments connected to it through touching ones whose mean
        probability is at least join_ratio times its own.
    cluster_mm: (joint) the segments `depth` keeps form objects (hypotheses) by single-link clustering
        at this 3D distance (composite objects: a bowl with fruit).
    cover_weight: (joint) exponent of the share of the network's probability mass a hypothesis covers,
        so that a part (one fruit) does not win over its whole object on colour alone.
    prompt_colour_weight: (joint) exponent of the share of a hypothesis's pixels whose colour word
        (`oryon.data.descriptions.colour_names`) is one the prompt names ("red and white mug": red or
        white pixels), in both views; prompts without colour words leave the score as it is. Training-free, so it transfers
        to objects the network never saw.
    prompt_size_weight: (joint) exponent of how well a hypothesis's visible size fits the prompt's
        size word ("small": diameter below SIZE_WORDS_MM["small"], "large": above SIZE_WORDS_MM["large"];
        `size_word_fit`), in both views; training-free like the colour words.
    prompt_shape_weight: (joint) the same for the prompt's shape word ("tall", "flat": height over width
        above / below SHAPE_WORD_RATIOS, the height measured along the supporting plane's normal;
        `shape_word_fit`).
    prompt_class_weight: (joint, in `OryonPipeline`) exponent of a hypothesis's class grounding score
        (`oryon.model.grounding`: an ImageNet classifier's view of its crop, weighed by the similarity
        of the class names to the prompt), over the best score among the view's hypotheses, in both
        views; training-free, so it transfers. 0: off (the classifier does not run).
    class_crop_px: (joint) side of the classifier's square crops (px); 128 was as good as 224 on
        validation and costs a third.
    class_tau: (joint) temperature of the class weights, softmax over the 1000 classes of the prompt's
        cosine with each class name: higher spreads the weight over more classes.
    class_share: (joint) a hypothesis takes the best class score of the hypotheses it contains or lies
        in (half of the smaller inside the larger), so that the classifier tells objects apart and leaves
        how much of one a hypothesis covers to the other cues; False: each hypothesis its own score.
    class_candidates: (joint, with prompt_class_weight > 0) this many more object segments of the view,
        the next by mean probability whatever it is, join the hypotheses on their own. Class scores only
        lower the other hypotheses (each is over its view's best), so such a candidate, floored at
        probability 1e-3, wins only under a high prompt_class_weight (validation: not worth it).
    counterpart_candidates: (joint, with the pose check) for each view's hypothesis in the best pair,
        this many object segments (or pairs of touching ones) of the other view, the likest to it by
        colour histogram times extent ratio whatever their probability, are paired with it as extra
        hypotheses after the ranked ones: where the network misses the object in one view but finds it
        in the other, the pose check can still find its counterpart. 0: off.
    counterpart_weight: (joint) such a pair scores the best pair's score times this times the colour
        likeness (Bhattacharyya coefficient, ^colour_weight) of the two; the prompt's cues are not read
        again: the best pair's score carries them.
    pose_check, pose_check_weight, pose_check_accept: (joint, in `OryonPipeline`) the pipeline
        estimates the pose with the best distinct hypothesis pairs in turn, up to `pose_check` of them
        (then the counterparts) or until one's pose confidence reaches `pose_check_accept`, and keeps
        the one whose pair score times confidence^pose_check_weight is highest: the wrong object in one
        view rarely registers onto the right one in the other. 1 = the best pair only, no extra registration.
    pose_check_screen: the pairs are compared by a quick registration (`oryon.registration.screening`),
        whose confidence then meets pose_check_accept and pose_check_weight (both chosen on full ones
        and kept: the same validation AR), and only the chosen pair is registered in full (should that
        fail, the next best, and so on); the confidence reported is the full one. False: every trial is
        a full registration (the session-8 check).
    """

    work_width: int = setting(320, ge=16)
    plane_inlier_mm: float = setting(6.0, gt=0.0)
    plane_normal_deg: float = setting(25.0, gt=0.0, le=90.0)
    plane_iterations: int = setting(200, ge=1)
    min_plane_fraction: float = setting(0.1, ge=0.0, le=1.0)
    depth_jump: float = setting(0.03, gt=0.0)
    concave_deg: float = setting(45.0, gt=0.0, le=180.0)
    normal_step_px: int = setting(1, ge=1)
    bridge_px: int = setting(0, ge=0)
    keep_threshold: float = setting(0.5, ge=0.0, le=1.0)
    holder_threshold: float = setting(0.35, ge=0.0, le=1.0)
    min_segment_px: int = setting(60, ge=0)
    max_segment_mm: float = setting(700.0, gt=0.0)
    border_px: int = setting(4, ge=0)
    seed: int = setting(0, ge=0)
    joint_candidates: int = setting(6, ge=1)
    joint_min_prob: float = setting(0.05, ge=0.0, le=1.0)
    colour_weight: float = setting(1.0, ge=0.0)
    size_weight: float = setting(0.0, ge=0.0)
    touch_mm: float = setting(10.0, ge=0.0)
    join_ratio: float = setting(0.75, ge=0.0, le=1.0)
    cluster_mm: float = setting(80.0, ge=0.0)
    cover_weight: float = setting(0.5, ge=0.0)
    prompt_colour_weight: float = setting(0.25, ge=0.0)
    prompt_size_weight: float = setting(1.0, ge=0.0)
    prompt_shape_weight: float = setting(1.0, ge=0.0)
    prompt_class_weight: float = setting(1.0, ge=0.0)
    class_crop_px: int = setting(128, ge=32)
    class_tau: float = setting(0.2, gt=0.0)
    class_candidates: int = setting(0, ge=0)
    class_share: bool = True
    counterpart_candidates: int = setting(2, ge=0)
    counterpart_weight: float = setting(1.0, ge=0.0)
    pose_check: int = setting(6, ge=1)
    pose_check_weight: float = setting(0.5, ge=0.0)
    pose_check_accept: float = setting(0.3, ge=0.0)
    pose_check_screen: bool = True

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass
class Segments:
    """RGB-D segments of one view at work resolution (h, w).

    labels: (h, w) int, segment id 0..n-1, NOT_SEGMENTED (-1) for the plane and missing depth.
    plane: (h, w) bool, the supporting plane's pixels (all False when none was found).
    structure: (n,) bool per segment, True when it is too large in 3D to be an object.
    points: (h, w, 3) camera points in mm (0 where depth is missing).
    up: (3,) unit normal of the supporting plane, on the camera's side; None when no plane was found.
    """

    labels: np.ndarray
    plane: np.ndarray
    structure: np.ndarray
    points: np.ndarray
    up: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.structure)


def point_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera points in mm of every pixel (0 where depth is missing)."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    z = depth.astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=-1)


def normal_map(points: np.ndarray, valid: np.ndarray, step: int) -> np.ndarray:
    """(H, W, 3) unit normals facing the camera, from central differences over `step` pixels
    (zero where a difference needs a pixel without depth)."""
    pad = np.pad(points, ((step, step), (step, step), (0, 0)), mode="edge")
    vpad = np.pad(valid, step, mode="constant")
    H, W = valid.shape

    def shifted(a, dv, du):
        return a[step + dv: step + dv + H, step + du: step + du + W]

    dx = shifted(pad, 0, step) - shifted(pad, 0, -step)
    dy = shifted(pad, step, 0) - shifted(pad, -step, 0)
    ok = valid & shifted(vpad, 0, step) & shifted(vpad, 0, -step) & shifted(vpad, step, 0) & shifted(vpad, -step, 0)
    n = np.cross(dx, dy)
    n *= np.where(np.sum(n * points, axis=-1, keepdims=True) > 0, -1.0, 1.0)  # face the camera (at the origin)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(ok[..., None] & (norm > 0), n / np.maximum(norm, 1e-12), 0.0)


def fit_plane_ransac(points: np.ndarray, inlier_mm: float, iterations: int, rng: np.random.Generator,
                     max_points: int = 4000) -> tuple[np.ndarray, float] | None:
    """Dominant plane of (N, 3) points (mm) by RANSAC, refined by least squares on its inliers.

    Returns (unit normal (3,), offset d) with n . x + d = 0, or None for fewer than 3 points.
    """
    if len(points) < 3:
        return None
    sample = points[rng.choice(len(points), min(max_points, len(points)), replace=False)]
    triples = sample[rng.integers(0, len(sample), (iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    good = length > 1e-9
    if not good.any():
        return None
    normals = normals[good] / length[good, None]
    offsets = -np.sum(normals * triples[good, 0], axis=1)
    counts = (np.abs(sample @ normals.T + offsets) < inlier_mm).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = sample[np.abs(sample @ normals[best] + offsets[best]) < inlier_mm]
    centre = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    return normal, float(-normal @ centre)


def rgbd_segments(depth: np.ndarray, K: np.ndarray, cfg: MaskRefineConfig) -> Segments:
    """Split a depth image into the supporting plane and 3D connected components of the rest.

    Args:
        depth: (h, w) depth in mm (0 = missing), already at work resolution; K: its (3, 3) intrinsics.
    """
    valid = depth > 0
    points = point_map(depth, K)
    normals = normal_map(points, valid, cfg.normal_step_px)
    has_normal = np.any(normals != 0, axis=-1)

    plane, up = np.zeros_like(valid), None
    rng = np.random.default_rng(cfg.seed)
    fit = fit_plane_ransac(points[valid & has_normal], cfg.plane_inlier_mm, cfg.plane_iterations, rng)
    if fit is not None:
        n, d = fit
        cos_tol = np.cos(np.radians(cfg.plane_normal_deg))
        candidate = valid & (np.abs(points @ n + d) < cfg.plane_inlier_mm) & (np.abs(normals @ n) >= cos_tol)
        if candidate.sum() >= cfg.min_plane_fraction * valid.sum():
            plane, up = candidate, (n if d > 0 else -n)  # the camera (the origin) is above the table
    nodes = valid & ~plane

    # edges to the right and down neighbours: the surface continues, or it breaks (a depth jump or a
    # concave crease, where an object meets another or the table)
    breaks = np.zeros_like(valid)
    links = []
    cos_concave = np.cos(np.radians(cfg.concave_deg))
    for dv, du in ((0, 1), (1, 0)):
        a = (slice(0, depth.shape[0] - dv), slice(0, depth.shape[1] - du))
        b = (slice(dv, None), slice(du, None))
        both = nodes[a] & nodes[b]
        z_a, z_b = depth[a], depth[b]
        smooth = np.abs(z_a - z_b) <= cfg.depth_jump * np.minimum(z_a, z_b)
        n_a, n_b = normals[a], normals[b]
        # concave where the normals converge along the step from a to b: (n_b - n_a) . (x_b - x_a) < 0
        concave = np.sum((n_b - n_a) * (points[b] - points[a]), axis=-1) < 0
        crease = concave & (np.sum(n_a * n_b, axis=-1) < cos_concave)
        cut = both & ~(smooth & ~crease)
        breaks[a] |= cut
        breaks[b] |= cut
        links.append((a, b, both & ~cut))
    # components of the core (pixels away from every break), so that a thin bridge of leaked pixels
    # cannot join two objects; the pixels along the breaks then join the nearest core segment
    if cfg.bridge_px > 0:
        breaks = ndimage.binary_dilation(breaks, iterations=cfg.bridge_px)
    core = nodes & ~breaks
    index = np.full(depth.shape, -1, np.int64)
    index[core] = np.arange(int(core.sum()))
    rows = [index[a][link & core[a] & core[b]] for a, b, link in links]
    cols = [index[b][link & core[a] & core[b]] for a, b, link in links]
    n_core = int(core.sum())
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n_core, n_core))
    n_seg, comp = connected_components(graph, directed=False)
    labels = np.full(depth.shape, NOT_SEGMENTED, np.int64)
    labels[core] = comp
    rim = nodes & ~core
    if rim.any() and n_seg:
        nearest = ndimage.distance_transform_edt(~core, return_indices=True)[1]
        nv, nu = nearest[0][rim], nearest[1][rim]
        z = depth[rim]
        close = np.abs(depth[nv, nu] - z) <= cfg.depth_jump * np.minimum(depth[nv, nu], z)
        labels[rim] = np.where(close, labels[nv, nu], NOT_SEGMENTED)

    structure = np.zeros(n_seg, bool)
    if n_seg:  # 3D bounding box of each segment: its points sorted by label, reduced per run
        order = np.argsort(labels, axis=None, kind="stable")
        order = order[labels.flat[order] >= 0]
        starts = np.flatnonzero(np.r_[True, np.diff(labels.flat[order]) > 0])
        seg_points = points.reshape(-1, 3)[order]
        extent = np.maximum.reduceat(seg_points, starts) - np.minimum.reduceat(seg_points, starts)
        structure = np.linalg.norm(extent, axis=-1) > cfg.max_segment_mm
    return Segments(labels, plane, structure, points, up)


def _segment_stats(prob: np.ndarray, segments: Segments, threshold: float, cfg: MaskRefineConfig):
    """Per segment: mean probability (n,), object-like (n,) bool, thresholded-mask pixels (n,)."""
    labels, n = segments.labels, segments.count
    seg = labels >= 0
    size = np.bincount(labels[seg], minlength=n)
    mean = np.bincount(labels[seg], weights=prob[seg], minlength=n) / np.maximum(size, 1)
    objects = ~segments.structure & (size >= cfg.min_segment_px)
    raw_in = np.where(objects, np.bincount(labels[seg & (prob > threshold)], minlength=n), 0)
    return mean, objects, raw_in


def _with_border(keep: np.ndarray, raw: np.ndarray, segments: Segments, objects: np.ndarray,
                 cfg: MaskRefineConfig) -> np.ndarray:
    """The kept segments' pixels, plus the thresholded mask outside object segments near them."""
    kept = selection_pixels(segments, keep)
    outside_objects = ~selection_pixels(segments, objects)
    near = ndimage.binary_dilation(kept, iterations=cfg.border_px) if cfg.border_px > 0 else kept
    return kept | (raw & outside_objects & near)


def _depth_keep(prob: np.ndarray, segments: Segments, threshold: float, cfg: MaskRefineConfig,
                stats=None) -> np.ndarray | None:
    """(n,) bool: the segments `select_segments` keeps; None when no object segment holds any of the
    thresholded mask (nothing to snap to)."""
    if segments.count == 0 or not (prob > threshold).any():
        return None
    mean, objects, raw_in = stats or _segment_stats(prob, segments, threshold, cfg)
    if raw_in.max() == 0:
        return None
    keep = objects & (mean >= cfg.keep_threshold)
    holder = int(np.argmax(raw_in))
    if mean[holder] >= cfg.holder_threshold or not keep.any():
        keep[holder] = True
    return keep


def select_segments(prob: np.ndarray, segments: Segments, threshold: float, cfg: MaskRefineConfig) -> np.ndarray:
    """Object mask at work resolution from the segments and the network's (h, w) probability map.

    Object segments are those neither too large in 3D (structure) nor too small to judge (fewer than
    cfg.min_segment_px pixels). Kept whole: every object segment whose mean probability reaches
    cfg.keep_threshold, and the one holding most of the thresholded mask when its mean reaches
    cfg.holder_threshold or when no segment is kept otherwise. Outside object segments the
    thresholded mask survives within cfg.border_px of the kept ones. Returns the thresholded mask
    unchanged when no object segment holds any of it (nothing to snap to).
    """
    stats = _segment_stats(prob, segments, threshold, cfg) if segments.count else None
    keep = _depth_keep(prob, segments, threshold, cfg, stats)
    if keep is None:
        return prob > threshold
    return _with_border(keep, prob > threshold, segments, stats[1], cfg)


def colour_histogram(rgb: np.ndarray) -> np.ndarray:
    """(15,) normalised colour histogram of (N, 3) uint8 pixels: 12 hue bins for coloured pixels,
    dark / mid / bright for the rest (grey, white and black have no hue). Coarse, so that the
    lighting of another scene moves few pixels to another bin."""
    hsv = cv2.cvtColor(np.asarray(rgb, np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV_FULL)[:, 0].astype(np.int64)
    coloured = (hsv[:, 1] >= 60) & (hsv[:, 2] >= 50)
    bins = np.where(coloured, hsv[:, 0] * 12 // 256, 12 + np.minimum(hsv[:, 2] * 3 // 256, 2))
    h = np.bincount(bins, minlength=15).astype(np.float64)
    return h / max(h.sum(), 1.0)


def bhattacharyya(hist_a: np.ndarray, hist_b: np.ndarray) -> np.ndarray:
    """Bhattacharyya coefficient of (..., B) normalised histograms (broadcast) -> (...), 1 = the same."""
    return np.sqrt(hist_a * hist_b).sum(-1)


def extent_ratio(extent_a: np.ndarray, extent_b: np.ndarray) -> np.ndarray:
    """Smaller over larger of two (broadcast) sizes, in (0, 1]."""
    return np.minimum(extent_a, extent_b) / np.maximum(extent_a, extent_b)


def selection_pixels(segments: Segments, selection: np.ndarray) -> np.ndarray:
    """(h, w) bool pixels of the (n,) bool segment selection."""
    return (segments.labels >= 0) & selection[np.maximum(segments.labels, 0)]


def principal_extents(points: np.ndarray) -> np.ndarray:
    """(3,) spread of (N, 3) points along their principal axes (2 std, mm), largest first."""
    if len(points) < 3:
        return np.zeros(3)
    return 2 * np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(points.T))[::-1], 0))


def visible_diameter(points: np.ndarray) -> float:
    """Diagonal (mm) of the box of (N, 3) points along their principal axes, from the 2nd to the 98th
    percentile of each (stray depth at the rim must not make an object large)."""
    if len(points) < 3:
        return 0.0
    centred = points - points.mean(axis=0)
    along = centred @ np.linalg.svd(centred, full_matrices=False)[2].T
    lo, hi = np.percentile(along, [2, 98], axis=0)
    return float(np.linalg.norm(hi - lo))


def size_word_fit(word: str | None, diameter_mm: float) -> float:
    """1 where a visible diameter agrees with the prompt's size word (or there is none); else the ratio
    by which it misses the word's bound: SIZE_WORDS_MM["small"] / d above it, d / SIZE_WORDS_MM["large"]
    below it, at least 0.02. Occlusion only shrinks what is seen, so "large" is judged softly."""
    if word == "small":
        return min(1.0, SIZE_WORDS_MM["small"] / max(diameter_mm, 1e-6))
    if word == "large":
        return max(min(1.0, diameter_mm / SIZE_WORDS_MM["large"]), 0.02)
    return 1.0


def shape_word_fit(word: str | None, points: np.ndarray, up: np.ndarray | None) -> float:
    """1 where (N, 3) object points standing on a plane of unit normal `up` agree with the prompt's
    shape word (or there is none, or no plane); else the ratio by which their height over width (2nd to
    98th percentile along `up` and along the widest direction within the plane) misses the word's
    SHAPE_WORD_RATIOS bound, at least 0.02."""
    if word not in SHAPE_WORD_RATIOS or up is None or len(points) < 3:
        return 1.0
    along = points @ up
    flat = points - along[:, None] * up
    flat = flat - flat.mean(axis=0)
    widest = np.linalg.svd(flat, full_matrices=False)[2][0]
    height, width = (float(np.subtract(*np.percentile(x, [98, 2]))) for x in (along, flat @ widest))
    ratio = height / max(width, 1e-6)
    bound = SHAPE_WORD_RATIOS[word]
    return max(min(1.0, ratio / bound if word == "tall" else bound / max(ratio, 1e-6)), 0.02)


def segment_adjacency(segments: Segments, touch_mm: float, gap_px: int = 2):
    """(n, n) sparse graph of segments that touch: pixels up to gap_px apart on the image grid, of
    two segments, whose 3D points are closer than touch_mm (a crease, not a depth jump)."""
    labels, points = segments.labels, segments.points
    rows, cols = [], []
    for dv, du in [(0, k) for k in range(1, gap_px + 1)] + [(k, 0) for k in range(1, gap_px + 1)]:
        h, w = labels.shape
        a, b = labels[: h - dv, : w - du], labels[dv:, du:]
        close = np.linalg.norm(points[: h - dv, : w - du] - points[dv:, du:], axis=-1) < touch_mm
        m = (a >= 0) & (b >= 0) & (a != b) & close
        rows += [a[m], b[m]]
        cols += [b[m], a[m]]
    r, c = (np.concatenate(x) if x else np.zeros(0, np.int64) for x in (rows, cols))
    return coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(segments.count, segments.count)).tocsr()


def _clusters(segments: Segments, members: np.ndarray, radius: float) -> list[np.ndarray]:
    """The members ((n,) bool) grouped into objects by single-link clustering: chains of segments
    less than `radius` (mm, 3D) apart. Returns one (n,) bool selection per group."""
    from scipy.spatial import cKDTree

    ids = np.flatnonzero(members)
    pts = [segments.points[segments.labels == k] for k in ids]
    pts = [p[:: max(1, len(p) // 500)] for p in pts]
    trees = [cKDTree(p) for p in pts]
    linked = np.eye(len(ids), dtype=bool)
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            linked[a, b] = linked[b, a] = bool(np.any(trees[a].query(pts[b], k=1, distance_upper_bound=radius)[0] < radius))
    n, comp = connected_components(coo_matrix(linked), directed=False)
    out = []
    for c in range(n):
        sel = np.zeros(len(members), bool)
        sel[ids[comp == c]] = True
        out.append(sel)
    return out


def _component(graph, members: np.ndarray, seed: int) -> np.ndarray:
    """(n,) bool: the segments among `members` ((n,) bool, holding `seed`) connected to `seed` through members."""
    ids = np.flatnonzero(members)
    _, comp = connected_components(graph[ids][:, ids], directed=False)
    out = np.zeros(len(members), bool)
    out[ids[comp == comp[np.searchsorted(ids, seed)]]] = True
    return out


def candidate_objects(mean: np.ndarray, objects: np.ndarray, graph, cfg: MaskRefineConfig,
                      extra: int = 0) -> list[np.ndarray]:
    """The likeliest objects of a view, as (n,) bool segment selections: each of the
    cfg.joint_candidates object segments of highest mean probability, with the segments connected to
    it through touching segments whose means are at least cfg.join_ratio times its own; then the
    `extra` next object segments by mean probability, each on its own (cfg.class_candidates)."""
    order = np.flatnonzero(objects)
    order = order[np.argsort(-mean[order], kind="stable")]
    seeds = order[mean[order] >= cfg.joint_min_prob][: cfg.joint_candidates]
    found = [_component(graph, objects & (mean >= cfg.join_ratio * mean[seed]), seed) for seed in seeds]
    taken = np.logical_or.reduce(found) if found else np.zeros(len(mean), bool)
    return found + [np.arange(len(mean)) == k for k in order[~taken[order]][:extra]]


def named_colour_share(named: np.ndarray, mask: np.ndarray) -> float:
    """Share of the (h, w) bool `mask`'s pixels that are `named` ((h, w) bool: of a colour the prompt
    says), at least 0.02: one word that lighting renamed must not veto an object."""
    return max(float(named[mask].mean()) if mask.any() else 0.0, 0.02)


def _relative_class_scores(class_scores, side: int, pixels: list[np.ndarray], share: bool = False) -> np.ndarray:
    """(k,) class grounding scores of a view's k hypothesis masks over their best (at least 1e-3), each
    distinct mask classified once; ones without class_scores. With `share`, a hypothesis takes the best
    score of the hypotheses it contains or lies in (half of the smaller inside the larger): the classifier
    tells objects apart, while the other cues judge how much of the object a hypothesis covers."""
    if class_scores is None:
        return np.ones(len(pixels))
    distinct = {m.tobytes(): m for m in pixels}
    scores = dict(zip(distinct, class_scores(side, list(distinct.values()))))
    k = np.array([scores[m.tobytes()] for m in pixels])
    if share and len(pixels) > 1:
        flat = np.stack([m.ravel() for m in pixels]).astype(np.float32)
        inter, size = flat @ flat.T, flat.sum(1)
        nested = inter >= 0.5 * np.maximum(np.minimum(size[:, None], size[None]), 1)
        k = np.max(np.where(nested, k[None], 0.0), axis=1)
    return np.maximum(k / max(k.max(), 1e-12), 1e-3)


def select_joint(probs: tuple[np.ndarray, np.ndarray], rgbs: tuple[np.ndarray, np.ndarray],
                 segments: tuple[Segments, Segments], threshold: float, cfg: MaskRefineConfig,
                 prompt: str | None = None, top: int = 1, class_scores=None,
                 counterparts: bool = False) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The `top` best (score, mask_a, mask_q) object hypotheses of both views at work resolution,
    choosing the object jointly, best first; with `counterparts` (for a pose check to judge), the
    best pair's `_counterparts` follow them (cfg.counterpart_candidates per view).

    probs, rgbs: (h, w) probabilities and (h, w, 3) uint8 images of each view; segments: theirs.
    The hypotheses of a view are its `candidate_objects` and the objects `select_segments` would keep
    (its segments clustered at cfg.cluster_mm). A pair of hypotheses scores
    p_a p_q colour^colour_weight size^size_weight (cover_a cover_q)^cover_weight, with p the mean
    probability, colour the Bhattacharyya coefficient of the colour histograms, size the ratio of the
    largest 3D extents and cover the share of the view's probability mass (over pixels of probability
    >= cfg.joint_min_prob) inside the hypothesis; times (named_a named_q)^prompt_colour_weight, with
    named the share of the hypothesis's pixels of a colour the prompt names (`named_colour_share`);
    times (fit_a fit_q)^prompt_size_weight, fit the hypothesis's `size_word_fit` to the prompt's size word,
    and the same with `shape_word_fit` and prompt_shape_weight for its shape word.
    class_scores: (view index 0 / 1, k (h, w) bool masks) -> (k,) class grounding scores
    (`oryon.model.grounding.ClassGrounding` on that view); with it, the pair's score is also multiplied
    by (class_a class_q)^prompt_class_weight, each over the best of its view.
    A view without hypotheses falls back to `select_segments` in both views (one pair, score 0).
    """
    grounded = class_scores is not None and cfg.prompt_class_weight > 0
    class_scores = class_scores if grounded else None

    def hypotheses(prob: np.ndarray, s: Segments) -> tuple:
        """A view's segment stats, segment adjacency and object hypotheses (segment selections)."""
        st, graph = _segment_stats(prob, s, threshold, cfg), segment_adjacency(s, cfg.touch_mm)
        h = candidate_objects(st[0], st[1], graph, cfg, cfg.class_candidates if grounded else 0)
        confident = _depth_keep(prob, s, threshold, cfg, st)
        if confident is not None:
            h += _clusters(s, confident, cfg.cluster_mm)
        return st, graph, h

    stats, graphs, hyps = zip(*map_threads(hypotheses, probs, segments))  # the views are independent
    if any(len(h) == 0 for h in hyps):
        return [(0.0, *(select_segments(p, s, threshold, cfg) for p, s in zip(probs, segments)))]
    words = prompt_colour_words(prompt) if prompt and cfg.prompt_colour_weight > 0 else set()
    size_word = prompt_size_word(prompt) if prompt and cfg.prompt_size_weight > 0 else None
    shape_word = prompt_shape_word(prompt) if prompt and cfg.prompt_shape_weight > 0 else None

    def describe(side: int) -> tuple[np.ndarray, ...]:
        """The cues of each hypothesis of one view (the factors of the pair score above)."""
        prob, rgb, s, hs = probs[side], rgbs[side], segments[side], hyps[side]
        pixels = [selection_pixels(s, keep) for keep in hs]
        points = [s.points[m] for m in pixels]
        mass = max(float(prob[prob >= cfg.joint_min_prob].sum()), 1e-6)
        named = None
        if words:  # colour-coded only where a hypothesis lies: the rest of the image is never read
            named, anywhere = np.zeros(rgb.shape[:2], bool), np.logical_or.reduce(pixels)
            named[anywhere] = np.isin(colour_codes(rgb[anywhere]), [COLOUR_CODE[w] for w in words])
        return (np.array([max(prob[m].mean(), 1e-3) for m in pixels]),  # class candidates: ~0
                np.array([colour_histogram(rgb[m]) for m in pixels]),
                np.array([max(principal_extents(x)[0], 1e-3) for x in points]),
                np.array([max(float(prob[m].sum()) / mass, 0.01) for m in pixels]),
                np.array([named_colour_share(named, m) if words else 1.0 for m in pixels]),
                np.array([size_word_fit(size_word, visible_diameter(x)) if size_word else 1.0
                          for x in points]),
                np.array([shape_word_fit(shape_word, x, s.up) for x in points]),
                _relative_class_scores(class_scores, side, pixels, cfg.class_share))

    # the views are independent (the classifier's crops included): two threads
    described = map_threads(describe, (0, 1))
    (p_a, h_a, e_a, c_a, n_a, z_a, f_a, k_a), (p_q, h_q, e_q, c_q, n_q, z_q, f_q, k_q) = described
    colour, size = bhattacharyya(h_a[:, None], h_q[None]), extent_ratio(e_a[:, None], e_q[None])  # (ka, kq)
    score = (p_a[:, None] * p_q[None] * colour ** cfg.colour_weight * size ** cfg.size_weight
             * (c_a[:, None] * c_q[None]) ** cfg.cover_weight
             * (n_a[:, None] * n_q[None]) ** cfg.prompt_colour_weight
             * (z_a[:, None] * z_q[None]) ** cfg.prompt_size_weight
             * (f_a[:, None] * f_q[None]) ** cfg.prompt_shape_weight
             * (k_a[:, None] * k_q[None]) ** cfg.prompt_class_weight)
    ranked, seen, best = [], set(), None
    for k in np.argsort(-score, axis=None, kind="stable"):
        ia, iq = np.unravel_index(k, score.shape)
        key = (hyps[0][ia].tobytes(), hyps[1][iq].tobytes())  # a segment cluster can also be a candidate
        if key in seen:
            continue
        seen.add(key)
        best = best or (ia, iq)
        ranked.append((float(score.flat[k]), *(_with_border(h[i], prob > threshold, s, st[1], cfg)
                                               for st, h, i, prob, s in zip(stats, hyps, (ia, iq), probs, segments))))
        if len(ranked) == top:
            break
    if counterparts and cfg.counterpart_candidates > 0:
        views = list(zip(segments, stats, rgbs, graphs, hyps, (h_a, h_q), (e_a, e_q)))
        known = {(a.tobytes(), q.tobytes()) for _, a, q in ranked}
        ranked += [pair for pair in _counterparts(best, ranked[0], views, cfg)
                   if (pair[1].tobytes(), pair[2].tobytes()) not in known]
    return ranked


def _counterparts(best: tuple[int, int], best_pair: tuple[float, np.ndarray, np.ndarray], views,
                  cfg: MaskRefineConfig) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(score, mask_a, mask_q) pairs of each hypothesis of the best pair (`best`: its hypothesis index in
    each view; `best_pair`: its ranked entry) with the cfg.counterpart_candidates object segments, or
    pairs of touching ones, of the other view likest to it (colour histogram Bhattacharyya coefficient
    times the ratio of the largest 3D extents), outside that view's best hypothesis and whatever their
    probability (see MaskRefineConfig.counterpart_candidates). A counterpart's mask is its segments'
    pixels only: the network saw nothing there to border it with. So a counterpart can be a ranked pair's
    segments again, tried once more without that border and at the counterpart score (validation:
    skipping those, or raising the ranked pair's score instead, scored lower).

    views: per view (segments, segment stats, image, `segment_adjacency`, hypotheses, their colour
    histograms, their largest extents), as `select_joint` has them.
    """

    def of_side(side: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
        other, out = 1 - side, []
        s, (_, objects, _), rgb, graph, hyps, _, _ = views[other]
        *_, hists, extents = views[side]
        seed_hist, seed_extent = hists[best[side]], extents[best[side]]
        ids = np.flatnonzero(objects & ~hyps[best[other]])
        if len(ids) == 0:
            return out
        # an object is often cut into two touching segments (a mug's inside and outside)
        touching = graph[ids][:, ids].tocoo()
        groups = [[i] for i in ids] + [[ids[i], ids[j]] for i, j in zip(touching.row, touching.col) if i < j]
        selections = [np.isin(np.arange(s.count), g) for g in groups]
        pixels = [selection_pixels(s, sel) for sel in selections]
        colour = bhattacharyya(np.array([colour_histogram(rgb[m]) for m in pixels]), seed_hist)
        extent = np.array([max(principal_extents(s.points[m])[0], 1e-3) for m in pixels])
        for j in np.argsort(-colour * extent_ratio(extent, seed_extent), kind="stable")[: cfg.counterpart_candidates]:
            pair_score = best_pair[0] * cfg.counterpart_weight * float(colour[j]) ** cfg.colour_weight
            out.append((pair_score, best_pair[1], pixels[j]) if side == 0 else (pair_score, pixels[j], best_pair[2]))
        return out

    return [pair for pairs in map_threads(of_side, (0, 1)) for pair in pairs]  # the sides are independent


def work_resolution(prob: np.ndarray, view: View, cfg: MaskRefineConfig):
    """The view's depth, intrinsics, image and (h, w) `prob`, resized to cfg.work_width, where segments
    are made: (depth (h, w) mm, K (3, 3), rgb (h, w, 3), prob (h, w))."""
    H, W = view.depth.shape
    w = min(cfg.work_width, W)
    h = max(1, round(H * w / W))
    scale = np.diag([w / W, h / H, 1.0])
    K = scale @ view.K
    K[0, 2], K[1, 2] = (view.K[0, 2] + 0.5) * w / W - 0.5, (view.K[1, 2] + 0.5) * h / H - 0.5  # pixel centres
    depth = cv2.resize(view.depth.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    rgb = cv2.resize(view.rgb, (w, h), interpolation=cv2.INTER_AREA)
    return depth, K, rgb, cv2.resize(prob.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


def _full_size(mask: np.ndarray, view: View) -> np.ndarray:
    H, W = view.depth.shape
    if mask.shape == (H, W):
        return mask
    return cv2.resize(mask.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR) >= 0.5


def refine_pair_hypotheses(probs: tuple[np.ndarray, np.ndarray], views: tuple[View, View], threshold: float,
                           cfg: MaskRefineConfig | None = None, prompt: str | None = None,
                           top: int = 1, class_scores=None,
                           counterparts: bool = False) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The `top` best jointly refined (score, (H, W) bool anchor mask, query mask), best first, then
    with `counterparts` the best pair's counterparts (`mask_refine=joint`, see the module doc and
    `select_joint`).

    probs: (h, w) object probabilities of each view at any resolution covering the whole image.
    prompt: the text prompt, whose colour words count with cfg.prompt_colour_weight.
    class_scores: class grounding of hypotheses (see `select_joint`), called with masks at work resolution.
    """
    cfg = cfg or MaskRefineConfig()
    work = [work_resolution(p, v, cfg) for p, v in zip(probs, views)]
    segments = tuple(map_threads(lambda w: rgbd_segments(w[0], w[1], cfg), work))
    ranked = select_joint((work[0][3], work[1][3]), (work[0][2], work[1][2]), segments, threshold, cfg, prompt, top,
                          class_scores, counterparts)
    return [(score, _full_size(a, views[0]), _full_size(q, views[1])) for score, a, q in ranked]


def refine_pair(probs: tuple[np.ndarray, np.ndarray], views: tuple[View, View], threshold: float,
                cfg: MaskRefineConfig | None = None, prompt: str | None = None,
                class_scores=None) -> tuple[np.ndarray, np.ndarray]:
    """Jointly refined (H, W) bool masks of anchor and query: the best of `refine_pair_hypotheses`."""
    return refine_pair_hypotheses(probs, views, threshold, cfg, prompt, class_scores=class_scores)[0][1:]


def refine_mask(prob: np.ndarray, view: View, threshold: float, cfg: MaskRefineConfig | None = None) -> np.ndarray:
    """Depth-refined object mask of a view.

    Args:
        prob: (h, w) object probability in 0..1 at any resolution covering the whole image (the
            network's grid or the image's); view: the RGB-D view (depth in mm, K).
        threshold: the probability above which the network's own mask is on.
    Returns:
        (H, W) bool mask at the view's size.
    """
    cfg = cfg or MaskRefineConfig()
    depth, K, _, prob_work = work_resolution(prob, view, cfg)
    return _full_size(select_segments(prob_work, rgbd_segments(depth, K, cfg), threshold, cfg), view)
