"""The ``oryon synth`` job: render tabletop scenes into a BOP dataset and sample scene pairs.

Layout written:
    OUT/models/                         obj_XXXXXX.ply (+ .glb), models_info.json, objects.json
    OUT/<split>/<scene:06d>/            rgb/, depth/, mask/, mask_visib/, scene_camera.json,
                                        scene_gt.json, scene_gt_info.json, scene_meta.json
    OUT/pairs/<split>.json              the pair list

Resumable: OUT/synth-<split>.json records the arguments the split is made with (a rerun with other
ones is refused, or restarts with `restart=True`); each scene is written into a hidden temp folder and renamed when complete; complete scenes
are skipped on restart and half-written ones discarded. Every scene depends only on (seed, split, scene id).
"""
from __future__ import annotations

import json
import math
import shutil
import time
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from oryon.data import bop
from oryon.data.asset_cache import cached_catalog_models, copy_models
from oryon.data.catalog import AssetConfig
from oryon.data.images import write_depth, write_image_atomic, write_mask
from oryon.data.meshes import load_render_model
from oryon.data.pairs import load_pairs, pair_summary, pairs_path, sample_pairs, save_pairs
from oryon.data.rendering import Renderer
from oryon.data.scenes import SynthConfig, add_same_category, render_scene, sample_scene, scene_object_ids
from oryon.errors import OryonInputError
from oryon.io import check_output_dir, files_digest, read_json, write_json_atomic

SPLITS = ("train", "val", "test")
# Which objects each split renders: validation = training objects in new scenes (scenes differ because
# every scene's random stream depends on the split name), so thresholds are never chosen on test objects.
OBJECT_SPLIT = {"train": "train", "val": "train", "test": "test"}
DEPTH_SCALE = 0.1  # mm per depth PNG unit
LATER_SETTINGS = ("same_category_prob", "floating_share")  # SynthConfig fields added after datasets were made


def scene_rng(seed: int, split: str, scene_id: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(split.encode()), scene_id])


def prepare_models(out_dir: str | Path, asset_config: AssetConfig = AssetConfig(), progress: bool = False) -> Path:
    """OUT/models from the cached catalog import (imported once per config)."""
    src = cached_catalog_models(asset_config, progress=progress)
    dst = Path(out_dir) / "models"
    stamp = dst / "import.json"
    if not (stamp.is_file() and read_json(stamp) == read_json(src / "import.json")):
        copy_models(src, dst)
    return dst


class _ModelStore:
    """Lazily loaded render (textured) and BOP (PLY) meshes of a models folder."""

    def __init__(self, models_dir: Path):
        self.dir = models_dir
        self.render: dict[int, object] = {}
        self.bop: dict[int, object] = {}

    def load(self, ids):
        for i in ids:
            if i not in self.render:
                self.render[i] = load_render_model(self.dir, i)
                self.bop[i] = bop._load_mesh(str(bop.model_path(self.dir, i)))
        return self.render, self.bop


def write_scene(scene_path: Path, views, meta: dict, rgb_ext: str = "png") -> None:
    """Write one rendered scene in BOP layout into `scene_path` (a temp folder)."""
    cams, gts, infos = {}, {}, {}
    for im, v in enumerate(views):
        write_image_atomic(bop.image_path(scene_path, "rgb", im, ext=rgb_ext), v.rgb)
        write_depth(bop.image_path(scene_path, "depth", im), v.depth, DEPTH_SCALE)
        for g, (m, mv) in enumerate(zip(v.masks, v.masks_visib)):
            write_mask(bop.image_path(scene_path, "mask", im, g), m)
            write_mask(bop.image_path(scene_path, "mask_visib", im, g), mv)
        cams[im] = {"cam_K": v.K, "depth_scale": DEPTH_SCALE, "T_w2c": v.T_w2c}
        gts[im] = v.gts
        infos[im] = [bop.gt_info_entry(m, mv, v.depth) for m, mv in zip(v.masks, v.masks_visib)]
    bop.write_scene_camera(scene_path, cams)
    bop.write_scene_gt_info(scene_path, infos)
    write_json_atomic(scene_path / "scene_meta.json", meta)
    bop.write_scene_gt(scene_path, gts)  # last: BopDataset lists scenes by their scene_gt.json


def render_split_scenes(out_dir: Path, split: str, scene_ids, seed: int, config: SynthConfig,
                        objects: dict[int, dict], models_info: dict[int, dict], store: _ModelStore,
                        renderer: Renderer, progress=None) -> tuple[float, int]:
    """Render the missing scenes of `scene_ids`; returns (seconds spent rendering, frames rendered)."""
    split_ids = sorted(i for i, m in objects.items() if m.get("split") == OBJECT_SPLIT[split])
    categories = {i: objects[i].get("category") for i in split_ids}
    render_s, frames = 0.0, 0
    for sid in scene_ids:
        final = bop.scene_dir(out_dir, split, sid)
        if (final / "scene_gt.json").is_file():
            if progress is not None:
                progress.update(1)
            continue
        tmp = final.with_name(f".tmp-{final.name}")
        shutil.rmtree(tmp, ignore_errors=True)  # left over from an interrupted run
        rng = scene_rng(seed, split, sid)
        ids, floating = scene_object_ids(split_ids, sid, seed, config), False
        if config.same_category_prob > 0 or config.floating_share > 0:  # own stream: other scenes stay as they were
            extra = np.random.default_rng([seed, zlib.crc32(split.encode()), sid, 31])
            if extra.random() < config.same_category_prob:
                ids = add_same_category(ids, split_ids, categories, extra)
            floating = bool(extra.random() < config.floating_share)
        spec = sample_scene(rng, ids, models_info, config, floating)
        render_models, bop_models = store.load(spec.obj_ids)
        t = time.perf_counter()
        views = render_scene(spec, render_models, bop_models, config, rng, renderer)
        render_s += time.perf_counter() - t
        frames += len(views)
        write_scene(tmp, views, {"table": spec.table, "lighting": spec.lighting.style, "seed": seed,
                                 "obj_ids": spec.obj_ids})
        if final.exists():  # an incomplete scene folder (no scene_gt.json) from elsewhere
            shutil.rmtree(final)
        tmp.rename(final)
        if progress is not None:
            progress.update(1)
    return render_s, frames


def _fingerprint(split: str, seed: int, config: SynthConfig, asset_config: AssetConfig,
                 models_from: str | Path | None) -> dict:
    """What the scenes of a split depend on (not the number of pairs: more pairs only add scenes)."""
    if models_from is None:
        models = {"catalogs": asset_config.identity()}
    else:
        src = Path(models_from)
        if not (src / "objects.json").is_file():
            raise OryonInputError(f"{src} is not a models folder (no objects.json): make one with `oryon add-object`")
        models = {"folder": files_digest([src / "objects.json", src / "models_info.json"])}
    # settings added after datasets were made count only when set, so those datasets stay valid
    defaults = asdict(SynthConfig())
    settings = {k: v for k, v in asdict(config).items() if not (k in LATER_SETTINGS and v == defaults[k])}
    return json.loads(json.dumps({"split": split, "seed": seed, "config": settings, "models": models}))


def _claim_folder(out_dir: Path, split: str, fingerprint: dict, restart: bool) -> None:
    """Refuse (or, with `restart`, wipe) a split made with other arguments; record this run's arguments.

    OUT/synth-<split>.json holds the fingerprint. The models folder is shared by both splits, so other
    models than those of the other split are refused even with `restart`.
    """
    def rendered(name: str) -> bool:
        return (out_dir / name).is_dir() and any((out_dir / name).iterdir())

    stamp = out_dir / f"synth-{split}.json"
    for other in out_dir.glob("synth-*.json"):
        record = read_json(other)
        if isinstance(record, dict) and other != stamp and rendered(str(record.get("split"))) and record.get("models") != fingerprint["models"]:
            raise OryonInputError(f"{out_dir} holds a {record.get('split')} split made with other models: "
                                  "use another folder")
    old = read_json(stamp) if stamp.is_file() else None
    if rendered(split) and old != fingerprint:
        made_elsewhere = not isinstance(old, dict)
        if not restart:
            what = ("scenes of unknown arguments" if made_elsewhere else
                    "scenes made with other " + ", ".join(k for k in fingerprint if old.get(k) != fingerprint[k]))
            raise OryonInputError(f"{out_dir} holds {split} {what}: use another folder, or --restart to delete "
                                  f"its {split} scenes and render them again")
        shutil.rmtree(out_dir / split, ignore_errors=True)
        pairs_path(out_dir, split).unlink(missing_ok=True)
    write_json_atomic(stamp, fingerprint)


def synthesize(out_dir: str | Path, split: str, n_pairs: int, seed: int = 0, config: SynthConfig = SynthConfig(),
               progress: bool = True, asset_config: AssetConfig = AssetConfig(),
               models_from: str | Path | None = None, restart: bool = False) -> dict:
    """Render scenes of `split`'s objects until `n_pairs` pairs can be sampled; write BOP data + pairs.

    Args:
        models_from: an imported models folder to use (e.g. with user meshes) instead of the catalogs.
        restart: a folder whose `split` was made with other arguments is wiped and rendered again
            (without it, such a folder is refused: resuming would mix two datasets).
    Returns a summary: scenes, images, pairs, objects, seconds, frames/s.
    """
    if split not in SPLITS:
        raise OryonInputError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    if n_pairs <= 0:
        raise OryonInputError(f"the number of pairs must be positive, got {n_pairs}")
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    check_output_dir(out_dir, "the output folder")
    _claim_folder(out_dir, split, _fingerprint(split, seed, config, asset_config, models_from), restart)
    if models_from is None:
        models_dir = prepare_models(out_dir, asset_config, progress=progress)
    else:
        models_dir = out_dir / "models"
        if Path(models_from).resolve() != models_dir.resolve():
            copy_models(models_from, models_dir)
    objects = {int(k): v for k, v in json.loads((models_dir / "objects.json").read_text()).items()}
    models_info = bop.read_models_info(models_dir / "models_info.json")
    if not any(m.get("split") == OBJECT_SPLIT[split] for m in objects.values()):
        raise OryonInputError(f"no {OBJECT_SPLIT[split]} objects in {models_dir / 'objects.json'}")
    min_matches = config.min_matches_train if split == "train" else config.min_matches_test
    min_px = int(config.min_px_visib * config.width * config.height / (640 * 480))
    n_scenes = max(config.min_scenes, math.ceil(n_pairs / config.pairs_per_scene))
    store, renderer = _ModelStore(models_dir), Renderer()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_scenes, desc=f"synth {split}", unit="scene")
    render_s, frames, done = 0.0, 0, 0
    pairs = []
    for _ in range(20):  # grow the scene set until enough pairs exist
        s, f = render_split_scenes(out_dir, split, range(done, n_scenes), seed, config, objects, models_info,
                                   store, renderer, bar)
        render_s, frames, done = render_s + s, frames + f, n_scenes
        try:
            pairs = sample_pairs(bop.BopDataset(out_dir, split), n_pairs, seed=seed, min_matches=min_matches,
                                 min_visib_fract=config.min_visib_fract, min_px_visib=min_px)
        except OryonInputError:  # no object in two scenes yet
            pairs = []
        if len(pairs) >= n_pairs:
            break
        n_scenes += max(2, n_scenes // 4)
        if bar is not None:
            bar.total = n_scenes
            bar.refresh()
    if bar is not None:
        bar.close()
    renderer.close()
    save_pairs(pairs_path(out_dir, split), pairs)
    n_frames = sum(len(list((bop.scene_dir(out_dir, split, s) / "rgb").iterdir())) for s in range(n_scenes))
    summary = {"split": split, "scenes": n_scenes, "images": n_frames, **pair_summary(pairs),
               "seconds": round(time.perf_counter() - t0, 1),
               "render_fps": round(frames / render_s, 2) if render_s > 0 else None}
    return summary


# ---------------------------------------------------------------- inspection
def stats(dataset_dir: str | Path, split: str, measure_fps: bool = True) -> dict:
    """Dataset statistics; optionally the rendering throughput on two frames of a fresh scene."""
    ds = bop.BopDataset(dataset_dir, split)
    scenes = ds.scene_ids()
    obj_ids, visib, dist, n_images = set(), [], [], 0
    for s in scenes:
        for im in ds.image_ids(s):
            n_images += 1
            for ann, info in zip(ds.gt(s, im), ds.gt_info(s, im) or [None] * len(ds.gt(s, im))):
                obj_ids.add(ann["obj_id"])
                dist.append(float(np.linalg.norm(ann["T_m2c"][:3, 3])))
                if info is not None:
                    visib.append(info["visib_fract"])
    cats = sorted({ds.objects.get(o, {}).get("category", "unknown") for o in obj_ids})
    out = {"split": split, "scenes": len(scenes), "images": n_images, "objects": len(obj_ids),
           "categories": cats, "annotations": len(dist),
           "visib_fract_mean": round(float(np.mean(visib)), 3) if visib else None,
           "camera_distance_mm": {"min": round(min(dist)), "median": round(float(np.median(dist))),
                                  "max": round(max(dist))} if dist else None}
    pp = pairs_path(dataset_dir, split)
    if pp.is_file():
        out["pairs"] = pair_summary(load_pairs(pp))
    if measure_fps and obj_ids:
        out["render_fps"] = round(measure_render_fps(ds, sorted(obj_ids)), 2)
    return out


def measure_render_fps(ds: bop.BopDataset, obj_ids: list[int], n_frames: int = 2,
                       config: SynthConfig = SynthConfig()) -> float:
    """Frames/s of full RGB-D + mask rendering on a fresh scene (after one warm-up frame)."""
    cfg = SynthConfig(**{**config.__dict__, "views_per_scene": n_frames + 1})
    rng = np.random.default_rng(12345)
    spec = sample_scene(rng, obj_ids[: cfg.objects_per_scene[1]], ds.models_info, cfg)
    render_models, bop_models = _ModelStore(ds.models_dir).load(spec.obj_ids)
    renderer = Renderer()
    first = type(spec)(**{**spec.__dict__, "T_w2c": spec.T_w2c[:1]})
    render_scene(first, render_models, bop_models, cfg, rng, renderer)  # GL context, shaders, uploads
    rest = type(spec)(**{**spec.__dict__, "T_w2c": spec.T_w2c[1:]})
    t = time.perf_counter()
    render_scene(rest, render_models, bop_models, cfg, rng, renderer)
    fps = n_frames / (time.perf_counter() - t)
    renderer.close()
    return fps
