"""BOP-format datasets: read and write models, scene JSONs, images, depth and masks.

Follows the BOP toolkit's published format (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md):

    DATASET/models/obj_000001.ply, models_info.json   (mm, Z up)
    DATASET/<split>/<scene:06d>/rgb|gray/<im:06d>.png|jpg
                               depth/<im:06d>.png     (uint16, x depth_scale -> mm)
                               mask/, mask_visib/<im:06d>_<gt:06d>.png
                               scene_camera.json, scene_gt.json, scene_gt_info.json

Oryon adds an optional ``models/objects.json`` with per-object names and prompts.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from oryon.data.images import read_depth, read_mask, read_rgb
from oryon.data.view import View
from oryon.errors import OryonInputError
from oryon.geometry import make_T
from oryon.io import read_json, write_json_atomic

IMAGE_KINDS = ("rgb", "gray", "depth", "mask", "mask_visib")


# ---------------------------------------------------------------- JSON
def _keys_to_int(d: dict) -> dict:
    return {int(k): v for k, v in d.items()}


# ---------------------------------------------------------------- scene JSONs
def parse_scene_camera(entry: dict) -> dict:
    """One scene_camera.json entry -> {"cam_K": (3, 3), "depth_scale": float, ["T_w2c": (4, 4)]}."""
    if "cam_K" not in entry:
        raise OryonInputError("scene_camera entry has no cam_K")
    K = np.asarray(entry["cam_K"], dtype=np.float64)
    if K.size != 9:
        raise OryonInputError(f"cam_K must have 9 values, got {K.size}")
    out = {"cam_K": K.reshape(3, 3), "depth_scale": float(entry.get("depth_scale", 1.0))}
    if "cam_R_w2c" in entry and "cam_t_w2c" in entry:
        out["T_w2c"] = make_T(entry["cam_R_w2c"], entry["cam_t_w2c"])
    return out


def read_scene_camera(scene_dir: str | Path) -> dict[int, dict]:
    return {k: parse_scene_camera(v) for k, v in _keys_to_int(read_json(Path(scene_dir) / "scene_camera.json")).items()}


def read_scene_gt(scene_dir: str | Path) -> dict[int, list[dict]]:
    """Per image id: list of {"obj_id": int, "T_m2c": (4, 4) mm}, in annotation (gt_idx) order."""
    raw = _keys_to_int(read_json(Path(scene_dir) / "scene_gt.json"))
    return {
        im: [{"obj_id": int(a["obj_id"]), "T_m2c": make_T(a["cam_R_m2c"], a["cam_t_m2c"])} for a in anns]
        for im, anns in raw.items()
    }


def read_scene_gt_info(scene_dir: str | Path) -> dict[int, list[dict]]:
    path = Path(scene_dir) / "scene_gt_info.json"
    return _keys_to_int(read_json(path)) if path.is_file() else {}


def write_scene_camera(scene_dir: str | Path, cameras: dict[int, dict]) -> None:
    """cameras: per image id {"cam_K": (3, 3), "depth_scale": float, optional "T_w2c": (4, 4)}."""
    out = {}
    for im, c in sorted(cameras.items()):
        e = {"cam_K": np.asarray(c["cam_K"]).reshape(-1).tolist(), "depth_scale": float(c["depth_scale"])}
        if "T_w2c" in c:
            e["cam_R_w2c"] = np.asarray(c["T_w2c"])[:3, :3].reshape(-1).tolist()
            e["cam_t_w2c"] = np.asarray(c["T_w2c"])[:3, 3].tolist()
        out[str(im)] = e
    write_json_atomic(Path(scene_dir) / "scene_camera.json", out)


def write_scene_gt(scene_dir: str | Path, gts: dict[int, list[dict]]) -> None:
    """gts: per image id a list of {"obj_id", "T_m2c" (4, 4) mm}."""
    out = {
        str(im): [
            {"cam_R_m2c": np.asarray(a["T_m2c"])[:3, :3].reshape(-1).tolist(),
             "cam_t_m2c": np.asarray(a["T_m2c"])[:3, 3].tolist(), "obj_id": int(a["obj_id"])}
            for a in anns
        ]
        for im, anns in sorted(gts.items())
    }
    write_json_atomic(Path(scene_dir) / "scene_gt.json", out)


def write_scene_gt_info(scene_dir: str | Path, infos: dict[int, list[dict]]) -> None:
    write_json_atomic(Path(scene_dir) / "scene_gt_info.json", {str(k): v for k, v in sorted(infos.items())})


def gt_info_entry(mask: np.ndarray, mask_visib: np.ndarray, depth: np.ndarray) -> dict:
    """BOP scene_gt_info fields for one annotation from its full and visible masks."""
    def bbox(m):
        ys, xs = np.nonzero(m)
        if len(xs) == 0:
            return [-1, -1, 0, 0]
        return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
    n_all = int(mask.sum())
    n_visib = int(mask_visib.sum())
    return {
        "bbox_obj": bbox(mask), "bbox_visib": bbox(mask_visib),
        "px_count_all": n_all, "px_count_valid": int((mask & (depth > 0)).sum()),
        "px_count_visib": n_visib, "visib_fract": float(n_visib / n_all) if n_all else 0.0,
    }


# ---------------------------------------------------------------- models
def compute_model_info(vertices: np.ndarray) -> dict:
    """models_info fields from (N, 3) vertices in mm: diameter = largest vertex-to-vertex distance."""
    from scipy.spatial import ConvexHull

    v = np.asarray(vertices, dtype=np.float64)
    try:
        hull = v[ConvexHull(v).vertices]
    except Exception:  # degenerate (flat) models: fall back to all vertices
        hull = v
    diffs = hull[:, None, :] - hull[None, :, :]
    diameter = float(np.sqrt((diffs ** 2).sum(-1)).max())
    lo, hi = v.min(0), v.max(0)
    return {
        "diameter": diameter,
        "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
        "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2]),
    }


def read_models_info(path: str | Path) -> dict[int, dict]:
    return _keys_to_int(read_json(path))


def write_models_info(path: str | Path, info: dict[int, dict]) -> None:
    write_json_atomic(path, {str(k): v for k, v in sorted(info.items())})


def model_path(models_dir: str | Path, obj_id: int) -> Path:
    return Path(models_dir) / f"obj_{obj_id:06d}.ply"


@lru_cache(maxsize=64)
def _load_mesh(path: str):
    import trimesh

    return trimesh.load(path, force="mesh", process=False)


# ---------------------------------------------------------------- paths
def scene_dir(root: str | Path, split: str, scene_id: int) -> Path:
    return Path(root) / split / f"{scene_id:06d}"


def image_path(scene_path: str | Path, kind: str, im_id: int, gt_idx: int | None = None, ext: str = "png") -> Path:
    """Path of an image of `kind` in IMAGE_KINDS; masks are named <im>_<gt>.png."""
    if kind not in IMAGE_KINDS:
        raise ValueError(f"unknown image kind {kind}")
    name = f"{im_id:06d}" if gt_idx is None else f"{im_id:06d}_{gt_idx:06d}"
    return Path(scene_path) / kind / f"{name}.{ext}"


# ---------------------------------------------------------------- dataset
class BopDataset:
    """Read access to one split of a BOP dataset (ours, Toyota-Light, LM, YCB-V, ...).

    Args:
        root: dataset folder holding ``models/`` (or ``models_eval/``) and ``<split>/``.
        split: split folder name, e.g. "test", "train", "val", "test_primesense".
    """

    def __init__(self, root: str | Path, split: str = "test"):
        self.root = Path(root)
        self.split = split
        if not (self.root / split).is_dir():
            raise OryonInputError(f"no split folder {self.root / split}")
        self.models_dir = next((self.root / d for d in ("models_eval", "models") if (self.root / d).is_dir()), self.root / "models")
        info_path = self.models_dir / "models_info.json"
        self.models_info: dict[int, dict] = read_models_info(info_path) if info_path.is_file() else {}
        objects_path = self.root / "models" / "objects.json"
        self.objects: dict[int, dict] = _keys_to_int(read_json(objects_path)) if objects_path.is_file() else {}
        self._cache: dict[tuple, dict] = {}

    def scene_path(self, scene_id: int) -> Path:
        return scene_dir(self.root, self.split, scene_id)

    def scene_ids(self) -> list[int]:
        return sorted(int(p.name) for p in (self.root / self.split).iterdir()
                      if p.is_dir() and p.name.isdigit() and (p / "scene_gt.json").is_file())

    def _scene_json(self, scene_id: int, which: str) -> dict:
        key = (scene_id, which)
        if key not in self._cache:
            reader = {"camera": read_scene_camera, "gt": read_scene_gt, "gt_info": read_scene_gt_info}[which]
            self._cache[key] = reader(self.scene_path(scene_id))
        return self._cache[key]

    def image_ids(self, scene_id: int) -> list[int]:
        return sorted(self._scene_json(scene_id, "gt"))

    def camera(self, scene_id: int, im_id: int) -> dict:
        return self._scene_json(scene_id, "camera")[im_id]

    def gt(self, scene_id: int, im_id: int) -> list[dict]:
        return self._scene_json(scene_id, "gt")[im_id]

    def gt_info(self, scene_id: int, im_id: int) -> list[dict]:
        return self._scene_json(scene_id, "gt_info").get(im_id, [])

    def _find_image(self, scene_id: int, kinds: tuple[str, ...], im_id: int, gt_idx: int | None = None) -> Path:
        for kind in kinds:
            for ext in ("png", "jpg", "tif"):
                p = image_path(self.scene_path(scene_id), kind, im_id, gt_idx, ext)
                if p.is_file():
                    return p
        raise OryonInputError(f"no {'/'.join(kinds)} image {im_id} in scene {scene_id} of {self.root / self.split}")

    def rgb(self, scene_id: int, im_id: int) -> np.ndarray:
        return read_rgb(self._find_image(scene_id, ("rgb", "gray"), im_id))

    def depth(self, scene_id: int, im_id: int) -> np.ndarray:
        """(H, W) float32 depth in mm."""
        return read_depth(self._find_image(scene_id, ("depth",), im_id), self.camera(scene_id, im_id)["depth_scale"])

    def view(self, scene_id: int, im_id: int) -> View:
        return View(self.rgb(scene_id, im_id), self.depth(scene_id, im_id), self.camera(scene_id, im_id)["cam_K"])

    def mask_visib(self, scene_id: int, im_id: int, gt_idx: int) -> np.ndarray:
        return read_mask(self._find_image(scene_id, ("mask_visib",), im_id, gt_idx))

    def mask(self, scene_id: int, im_id: int, gt_idx: int) -> np.ndarray:
        return read_mask(self._find_image(scene_id, ("mask",), im_id, gt_idx))

    def model(self, obj_id: int):
        """The object's mesh (trimesh, mm)."""
        path = model_path(self.models_dir, obj_id)
        if not path.is_file():
            raise OryonInputError(f"missing model {path}")
        return _load_mesh(str(path))

    def object_name(self, obj_id: int) -> str:
        return self.objects.get(obj_id, {}).get("name", f"object {obj_id}")
