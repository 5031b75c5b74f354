"""Scene pairs (anchor A, query Q, object O, prompt) and their ground-truth correspondences (supp. Sec. 3).

Works on any BOP dataset: ours (prompts from ``models/objects.json``) or a real one such as Toyota-Light
(prompts from a user mapping, else "object <id>").
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from oryon.data.bop import BopDataset
from oryon.errors import OryonInputError
from oryon.io import read_json, write_json_atomic
from oryon.geometry import backproject, backproject_pixels, project, relative_pose, transform_points


@dataclass
class Pair:
    """Object `obj_id` seen in image (scene_a, im_a) as annotation gt_idx_a and in (scene_q, im_q)."""

    pair_id: int
    obj_id: int
    scene_a: int
    im_a: int
    gt_idx_a: int
    scene_q: int
    im_q: int
    gt_idx_q: int
    prompt: str
    T_aq: np.ndarray          # (4, 4) mm: object points in A's camera frame -> Q's camera frame
    n_matches: int = -1       # GT correspondences found when sampled (-1: not computed)


def save_pairs(path: str | Path, pairs: list[Pair]) -> None:
    """Write a pair list as JSON (atomically)."""
    rows = []
    for p in pairs:
        d = asdict(p)
        d["T_aq"] = np.asarray(p.T_aq).reshape(-1).tolist()
        rows.append(d)
    write_json_atomic(path, {"version": 1, "pairs": rows})


def load_pairs(path: str | Path) -> list[Pair]:
    data = read_json(path)
    try:
        rows = data["pairs"] if isinstance(data, dict) else data
        return [Pair(**{**r, "T_aq": np.asarray(r["T_aq"], dtype=np.float64).reshape(4, 4)}) for r in rows]
    except (TypeError, KeyError, ValueError) as err:
        raise OryonInputError(f"malformed pair list {path}: {err}") from None


def object_prompt(dataset: BopDataset, obj_id: int, prompts: dict[int, str] | None = None) -> str:
    """Default prompt of an object: user mapping > objects.json description > name > "object <id>"."""
    if prompts and obj_id in prompts:
        return prompts[obj_id]
    meta = dataset.objects.get(obj_id, {})
    return meta.get("description") or meta.get("name") or f"object {obj_id}"


def visible_points(dataset: BopDataset, scene_id: int, im_id: int, gt_idx: int) -> tuple[np.ndarray, np.ndarray]:
    """Back-projected visible pixels of one annotation: (N, 3) camera points (mm) and (N, 2) pixels (u, v)."""
    depth = dataset.depth(scene_id, im_id)
    mask = dataset.mask_visib(scene_id, im_id, gt_idx)
    return backproject(depth, dataset.camera(scene_id, im_id)["cam_K"], mask)


def gt_correspondences(dataset: BopDataset, pair: Pair, max_dist_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth pixel matches of a pair: A's visible object points moved into Q by T_aq, matched to
    their nearest visible Q point within `max_dist_mm`.

    Returns:
        uv_a (M, 2) int and uv_q (M, 2) int pixels (u, v).
    """
    pa, uva = visible_points(dataset, pair.scene_a, pair.im_a, pair.gt_idx_a)
    pq, uvq = visible_points(dataset, pair.scene_q, pair.im_q, pair.gt_idx_q)
    return match_points(pa, uva, pq, uvq, pair.T_aq, max_dist_mm)


def match_points(pa, uva, pq, uvq, T_aq, max_dist_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour matches of (Na, 3) points pa (A frame, moved by T_aq) to (Nq, 3) points pq."""
    if len(pa) == 0 or len(pq) == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64)
    dist, nn = cKDTree(pq).query(transform_points(T_aq, pa), distance_upper_bound=max_dist_mm)
    ok = dist <= max_dist_mm
    return uva[ok].astype(np.int64), uvq[nn[ok]].astype(np.int64)


def reprojection_error(dataset: BopDataset, pair: Pair, uv_a: np.ndarray, uv_q: np.ndarray) -> np.ndarray:
    """(M,) pixel distance between uv_q and uv_a lifted with A's depth, moved by T_aq, projected into Q."""
    pts = backproject_pixels(dataset.depth(pair.scene_a, pair.im_a), dataset.camera(pair.scene_a, pair.im_a)["cam_K"], uv_a)
    uv = project(transform_points(pair.T_aq, pts), dataset.camera(pair.scene_q, pair.im_q)["cam_K"])
    return np.linalg.norm(uv - uv_q, axis=1)


def _truncated(bbox: list[int], width: int, height: int) -> bool:
    """Whether an (x, y, w, h) box touches the image border (the object runs out of the image)."""
    x, y, w, h = bbox
    return x <= 0 or y <= 0 or x + w >= width or y + h >= height


MIN_VISIB_FRACT, MIN_PX_VISIB = 0.3, 300  # an annotation seen less than this is not used


def visible_enough(info: dict, min_visib_fract: float = MIN_VISIB_FRACT, min_px_visib: int = MIN_PX_VISIB) -> bool:
    """Whether a BOP gt_info entry shows its object enough: visible fraction and visible pixels."""
    return info["visib_fract"] >= min_visib_fract and info["px_count_visib"] >= min_px_visib


def _occurrences(dataset: BopDataset, min_visib_fract: float, min_px_visib: int, allow_truncated: bool
                 ) -> dict[int, list[tuple]]:
    """obj_id -> [(scene, im, gt_idx)] of annotations visible enough to be used."""
    occ: dict[int, list[tuple]] = {}
    for s in dataset.scene_ids():
        size = None
        for im in dataset.image_ids(s):
            infos = dataset.gt_info(s, im)
            for g, ann in enumerate(dataset.gt(s, im)):
                if infos:
                    info = infos[g]
                    if not visible_enough(info, min_visib_fract, min_px_visib):
                        continue
                    if not allow_truncated:
                        size = size or dataset.mask_visib(s, im, g).shape[::-1]
                        if _truncated(info["bbox_obj"], *size):
                            continue
                occ.setdefault(ann["obj_id"], []).append((s, im, g))
    return occ


def sample_pairs(dataset: BopDataset, n: int, seed: int = 0, min_matches: int = 100,
                 min_visib_fract: float = MIN_VISIB_FRACT, min_px_visib: int = MIN_PX_VISIB,
                 prompts: dict[int, str] | None = None, max_dist_mm: float = 2.0,
                 allow_truncated: bool = False, max_tries_factor: int = 20) -> list[Pair]:
    """Sample n pairs as in supp. Sec. 3: a random object O, a random anchor image A showing O, a random
    query image Q showing O from a different scene; T_aq = T_q T_a^-1. Pairs with fewer than
    `min_matches` GT correspondences are rejected (the paper uses 100 for training, none for test).
    Annotations seen less than `min_visib_fract` / `min_px_visib`, or (unless `allow_truncated`) cut by
    the image border, are not used.

    Returns fewer than n pairs when the dataset cannot provide them (after n x max_tries_factor tries).
    """
    occ = _occurrences(dataset, min_visib_fract, min_px_visib, allow_truncated)
    # objects seen in at least two scenes
    objs = sorted(o for o, lst in occ.items() if len({s for s, _, _ in lst}) >= 2)
    if not objs:
        raise OryonInputError(f"no object of {dataset.root / dataset.split} is visible in two different scenes")
    rng = np.random.default_rng(seed)
    pairs, seen, tries = [], set(), 0
    while len(pairs) < n and tries < n * max_tries_factor:
        tries += 1
        o = objs[rng.integers(len(objs))]
        a = occ[o][rng.integers(len(occ[o]))]
        qs = [x for x in occ[o] if x[0] != a[0]]
        q = qs[rng.integers(len(qs))]
        if (o, a, q) in seen:
            continue
        seen.add((o, a, q))
        T_a = dataset.gt(a[0], a[1])[a[2]]["T_m2c"]
        T_q = dataset.gt(q[0], q[1])[q[2]]["T_m2c"]
        pair = Pair(len(pairs), int(o), int(a[0]), int(a[1]), int(a[2]), int(q[0]), int(q[1]), int(q[2]),
                    object_prompt(dataset, o, prompts), relative_pose(T_a, T_q))
        pair.n_matches = len(gt_correspondences(dataset, pair, max_dist_mm)[0])
        if pair.n_matches < min_matches:
            continue
        pairs.append(pair)
    return pairs


def pairs_path(root: str | Path, split: str) -> Path:
    return Path(root) / "pairs" / f"{split}.json"


def pair_summary(pairs: list[Pair]) -> dict:
    """Counts for reports: pairs, objects, matches (median)."""
    m = [p.n_matches for p in pairs if p.n_matches >= 0]
    return {"pairs": len(pairs), "objects": len({p.obj_id for p in pairs}),
            "median_matches": float(np.median(m)) if m else None}

