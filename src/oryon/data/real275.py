"""REAL275 (NOCS `real_test`) -> BOP, following the Oryon authors' preparation (jcorsetti/oryon
`prepare_nocs.sh`, `scripts/data/*nocs*.py`, `utils/data/nocs.py`).

Input, as NOCS distributes it (`real_test.zip`, `obj_models.zip`, `gts.zip` unzipped into one folder):

    NOCS/real_test/scene_<s>/<im:04d>_color.png, _depth.png (uint16 mm), _mask.png (instance ids,
                             255 = background), _meta.txt ("<mask_id> <class_id> <model name>" per line)
    NOCS/obj_models/real_test/<model name>.obj         (metres)
    NOCS/gts/real_test/results_real_test_scene_<s>_<im:04d>.pkl   ({"gt_RTs": (N, 4, 4), ...})

(`NOCS/split/real_test/` is accepted too: the authors' layout.) What the authors do, and so do we:
- models: vertices x 1000 (metres -> mm), faces from the .obj; bottles, bowls and cans get one continuous
  symmetry about the model's z axis (`nocs_bop_models.py`; see `symmetry_axis`);
- poses: NOCS `gt_RTs` carry the object scale in the rotation (s R | t): each row of the 3x3 block is
  divided by its norm, translations are metres (-> mm here);
- annotations: the meta lines whose mask id appears in the mask image, in file order, pair one to one
  with `gt_RTs` (`make_detections` + `get_item_metadata`);
- camera: the fixed REAL275 intrinsics (NOCS issue 54).
Differences, on purpose: `diameter` is the exact largest vertex distance (BOP's definition; the
authors approximate it from the extreme points), and ground-truth pickles go through a restricted
unpickler (numpy arrays and builtins only).

Output: a BOP dataset `OUT/models/obj_<id>.ply`, `models_info.json`, `objects.json` (names; prompts
come with `oryon import-pairs`) and `OUT/test/<s:06d>/` with rgb, depth, mask_visib and the scene JSONs.
Object ids: the model names in sorted order, from 1.
"""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from oryon.data.bop import (
    compute_model_info,
    image_path,
    model_path,
    write_models_info,
    write_scene_camera,
    write_scene_gt,
    write_scene_gt_info,
)
from oryon.data.images import write_depth, write_mask
from oryon.data.safe_pickle import load_numpy_pickle
from oryon.errors import OryonInputError
from oryon.io import read_json, write_json_atomic

REAL275_K = np.array([[591.0125, 0.0, 322.525], [0.0, 590.16775, 244.11084], [0.0, 0.0, 1.0]])
SYMMETRIC_CATEGORIES = ("bottle", "bowl", "can")
BACKGROUND_ID = 255
MM_PER_M = 1000.0


def _find(root: Path, *candidates: str) -> Path:
    for c in candidates:
        if (root / c).is_dir():
            return root / c
    raise OryonInputError(f"{root} is not a REAL275 folder: none of {', '.join(candidates)} exists")


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) triangles of a Wavefront .obj (polygons fanned into triangles)."""
    vertices, faces = [], []
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError as e:
        raise OryonInputError(f"cannot read {path}: {e.strerror}") from None
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v" and len(parts) >= 4:
            vertices.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f" and len(parts) >= 4:
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]   # obj indices are 1-based or negative
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    if not vertices or not faces:
        raise OryonInputError(f"{path} holds no mesh (vertices and faces)")
    return np.asarray(vertices, np.float64), np.asarray(faces, np.int64)


def model_symmetries(name: str, axis: str) -> dict:
    """BOP symmetry fields of a REAL275 model: continuous about `axis` for bottles, bowls and cans."""
    if not any(c in name for c in SYMMETRIC_CATEGORIES):
        return {}
    return {"symmetries_continuous": [{"axis": [int(a == axis) for a in "xyz"], "offset": [0, 0, 0]}]}


def convert_models(models_src: Path, models_out: Path, symmetry_axis: str = "z") -> dict[str, int]:
    """PLY (mm) + models_info.json + objects.json for every .obj; returns {model name: obj_id}."""
    import trimesh

    names = sorted(p.stem for p in models_src.glob("*.obj"))
    if not names:
        raise OryonInputError(f"no .obj models in {models_src}")
    models_out.mkdir(parents=True, exist_ok=True)
    info, objects = {}, {}
    for obj_id, name in enumerate(names, start=1):
        vertices, faces = read_obj(models_src / f"{name}.obj")
        vertices = vertices * MM_PER_M
        trimesh.Trimesh(vertices, faces, process=False).export(model_path(models_out, obj_id))
        info[obj_id] = compute_model_info(vertices) | model_symmetries(name, symmetry_axis)
        category = next((c for c in ("bottle", "bowl", "camera", "can", "laptop", "mug") if name.startswith(c)), "")
        objects[str(obj_id)] = {"name": name, "model_name": name, "category": category}
    write_models_info(models_out / "models_info.json", info)
    write_json_atomic(models_out / "objects.json", objects)
    return {name: obj_id for obj_id, name in enumerate(names, start=1)}


def read_meta(path: Path) -> list[tuple[int, int, str]]:
    """(mask_id, class_id, model name) per line of a NOCS `_meta.txt`."""
    rows = []
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise OryonInputError(f"cannot read {path}: {e.strerror}") from None
    for n, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 3:
            raise OryonInputError(f"{path}:{n}: expected '<mask_id> <class_id> <model name>', got {line!r}")
        rows.append((int(parts[0]), int(parts[1]), parts[-1]))
    return rows


def remove_scale(RT: np.ndarray) -> np.ndarray:
    """NOCS (s R | t) in metres -> rigid (4, 4) in mm: rows of the 3x3 block divided by their norms."""
    T = np.array(RT, dtype=np.float64)
    T[:3, :3] /= np.linalg.norm(T[:3, :3], axis=1, keepdims=True)
    T[:3, 3] *= MM_PER_M
    T[3] = [0, 0, 0, 1]
    return T


def read_depth_mm(path: Path) -> np.ndarray:
    """NOCS depth -> (H, W) uint16 mm (16-bit PNG, or the 3 x 8-bit encoding: G * 256 + R in BGR order)."""
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise OryonInputError(f"cannot read depth {path}")
    if depth.ndim == 3:
        depth = depth[:, :, 1].astype(np.uint16) * 256 + depth[:, :, 2].astype(np.uint16)
    return depth.astype(np.uint16)


def _image_ids(scene: Path) -> list[int]:
    return sorted(int(p.name[:4]) for p in scene.glob("*_color.png") if re.fullmatch(r"\d{4}_color\.png", p.name))


def convert_scene(scene_src: Path, scene_out: Path, scene_id: int, gts_dir: Path, obj_ids: dict[str, int]) -> int:
    """One `scene_<s>` folder -> BOP scene; returns the number of images."""
    cameras, gts, infos = {}, {}, {}
    for im in _image_ids(scene_src):
        base = scene_src / f"{im:04d}"
        meta = read_meta(Path(f"{base}_meta.txt"))
        mask = cv2.imread(f"{base}_mask.png", cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise OryonInputError(f"cannot read mask {base}_mask.png")
        if mask.ndim == 3:
            mask = mask[:, :, 2]
        present = [row for row in meta if row[0] != BACKGROUND_ID and np.any(mask == row[0])]
        gt_file = gts_dir / f"results_real_test_scene_{scene_id}_{im:04d}.pkl"
        gt = load_numpy_pickle(gt_file)
        if not isinstance(gt, dict) or "gt_RTs" not in gt:
            raise OryonInputError(f"{gt_file} has no 'gt_RTs'")
        RTs = np.asarray(gt["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4)
        if len(RTs) != len(present):
            raise OryonInputError(f"{gt_file}: {len(RTs)} poses for {len(present)} instances in {base}_mask.png")
        if "gt_class_ids" in gt and list(np.asarray(gt["gt_class_ids"]).reshape(-1)) != [c for _, c, _ in present]:
            raise OryonInputError(f"{gt_file}: class ids differ from {base}_meta.txt")
        depth = read_depth_mm(Path(f"{base}_depth.png"))
        image_path(scene_out, "rgb", im).parent.mkdir(parents=True, exist_ok=True)
        image_path(scene_out, "depth", im).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f"{base}_color.png", image_path(scene_out, "rgb", im))
        write_depth(image_path(scene_out, "depth", im), depth, depth_scale=1.0)
        gts[im], infos[im] = [], []
        for gt_idx, ((mask_id, _, name), RT) in enumerate(zip(present, RTs)):
            if name not in obj_ids:
                raise OryonInputError(f"{base}_meta.txt names {name!r}, which has no model in obj_models/real_test")
            visible = mask == mask_id
            write_mask(image_path(scene_out, "mask_visib", im, gt_idx), visible)
            ys, xs = np.nonzero(visible)
            gts[im].append({"obj_id": obj_ids[name], "T_m2c": remove_scale(RT)})
            infos[im].append({"bbox_visib": [int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1],
                              "px_count_visib": int(visible.sum()),
                              "px_count_valid": int((visible & (depth > 0)).sum())})
        cameras[im] = {"cam_K": REAL275_K, "depth_scale": 1.0}
    write_scene_camera(scene_out, cameras)
    write_scene_gt_info(scene_out, infos)
    write_scene_gt(scene_out, gts)   # last: its presence marks the scene as done
    return len(cameras)


def convert_real275(nocs_root: str | Path, out: str | Path, symmetry_axis: str = "z", progress: bool = True) -> dict:
    """Convert REAL275's real_test to BOP at `out` (resumable per scene). Returns a summary."""
    nocs_root, out = Path(nocs_root), Path(out)
    if symmetry_axis not in ("x", "y", "z"):
        raise OryonInputError(f"symmetry axis must be x, y or z, got {symmetry_axis!r}")
    if not nocs_root.is_dir():
        raise OryonInputError(f"no such folder: {nocs_root}")
    images_src = _find(nocs_root, "real_test", "split/real_test")
    models_src = _find(nocs_root, "obj_models/real_test")
    gts_dir = _find(nocs_root, "gts/real_test")
    obj_ids = convert_models(models_src, out / "models", symmetry_axis)
    scenes = sorted((p for p in images_src.iterdir() if re.fullmatch(r"scene_\d+", p.name)),
                    key=lambda p: int(p.name.split("_")[1]))
    if not scenes:
        raise OryonInputError(f"no scene_<n> folders in {images_src}")
    n_images = 0
    for scene in tqdm(scenes, desc="REAL275 -> BOP", disable=not progress):
        scene_id = int(scene.name.split("_")[1])
        scene_out = out / "test" / f"{scene_id:06d}"
        if (scene_out / "scene_gt.json").is_file():
            n_images += len(read_json(scene_out / "scene_gt.json"))
            continue
        n_images += convert_scene(scene, scene_out, scene_id, gts_dir, obj_ids)
    return {"objects": len(obj_ids), "scenes": len(scenes), "images": n_images, "out": str(out)}
