"""`oryon doctor PATH`: check a dataset or an input set and list every problem found, each with its fix.

A dataset is a BOP folder (``models/``, ``<split>/<scene>/``, ``pairs/<split>.json``); an input set is a
folder with ``anchor_rgb.png``, ``anchor_depth.png``, ``anchor_camera.json`` and the same for ``query``
(the layout of the bundled example). Unlike the other commands, which stop at the first bad input,
the doctor keeps going and reports everything at once.
"""
from __future__ import annotations

import warnings
from pathlib import Path

from oryon.errors import OryonInputError, OryonWarning

SIDES = ("anchor", "query")


def _collect(problems: list[str], what: str, check, fix: str) -> object | None:
    """Run `check()`; record its error or warnings as "what: message -> fix" lines."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", OryonWarning)
        try:
            result = check()
        except OryonInputError as e:
            problems.append(f"{what}: {e} -> {fix}")
            result = None
    problems += [f"{what}: warning: {w.message} -> {fix}" for w in caught if issubclass(w.category, OryonWarning)]
    return result


def check_inputs(folder: Path) -> list[str]:
    """Problems of an input set (see the module docstring)."""
    from oryon.data.bop import read_depth, read_rgb
    from oryon.data.view import load_intrinsics, load_view

    problems: list[str] = []
    for side in SIDES:
        rgb, depth, camera = (folder / f"{side}_{kind}" for kind in ("rgb.png", "depth.png", "camera.json"))
        parts = [_collect(problems, rgb.name, lambda: read_rgb(rgb), "give an 8-bit colour image"),
                 _collect(problems, depth.name, lambda: read_depth(depth), "give the 16-bit depth PNG"),
                 _collect(problems, camera.name, lambda: load_intrinsics(camera),
                          'give {"cam_K": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "depth_scale": mm per unit}')]
        if all(p is not None for p in parts):  # each file is fine alone: check them together
            _collect(problems, side, lambda: load_view(rgb, depth, camera, name=side),
                     f"make the {side} files agree (same size, depth scale and intrinsics of this camera)")
    return problems


def check_dataset(root: Path) -> list[str]:
    """Problems of a BOP dataset: models, scene JSONs and images of every scene, and the pair lists."""
    from oryon.data.bop import BopDataset, read_json, read_models_info
    from oryon.data.pairs import load_pairs

    problems: list[str] = []
    models = root / "models"
    if not (models / "models_info.json").is_file():
        problems.append(f"{models / 'models_info.json'} is missing -> run `oryon synth` or `oryon add-object`")
    else:
        info = _collect(problems, "models", lambda: read_models_info(models / "models_info.json"),
                        "rewrite models_info.json (BOP format)") or {}
        for obj_id in info:
            if not (models / f"obj_{obj_id:06d}.ply").is_file():
                problems.append(f"object {obj_id}: mesh obj_{obj_id:06d}.ply is missing -> add it again with "
                                "`oryon add-object`")
    if (models / "objects.json").is_file():
        _collect(problems, "models", lambda: read_json(models / "objects.json"), "rewrite objects.json")
    splits = [d.name for d in sorted(root.iterdir()) if d.is_dir() and d.name not in ("models", "pairs")
              and not d.name.startswith(".")]
    for split in splits:
        ds = _collect(problems, f"split {split}", lambda: BopDataset(root, split), "check the split folder")
        if ds is None:
            continue
        scene_dirs = [p for p in sorted((root / split).iterdir()) if p.is_dir() and p.name.isdigit()]
        for sd in scene_dirs:
            if not (sd / "scene_gt.json").is_file():
                problems.append(f"{split}/{sd.name}: no scene_gt.json (unfinished scene) -> rerun `oryon synth` "
                                "to render it again, or delete the folder")
                continue
            sid = int(sd.name)
            for im_id in _collect(problems, f"{split}/{sd.name}", lambda: ds.image_ids(sid),
                                  "rewrite scene_gt.json") or []:
                _collect(problems, f"{split}/{sd.name} image {im_id}", lambda: ds.view(sid, im_id).validate(),
                         "render the scene again (`oryon synth --restart`) or fix the image files")
        plist = root / "pairs" / f"{split}.json"
        if plist.is_file():
            pairs = _collect(problems, f"pairs/{split}.json", lambda: load_pairs(plist), "rerun `oryon synth`") or []
            known = {int(p.name) for p in scene_dirs if (p / "scene_gt.json").is_file()}
            for pair in pairs:
                missing = {pair.scene_a, pair.scene_q} - known
                if missing:
                    problems.append(f"pairs/{split}.json pair {pair.pair_id}: scene(s) {sorted(missing)} missing "
                                    "-> rerun `oryon synth` with the same arguments")
    if not splits:
        problems.append(f"{root} has no split folder (e.g. test/) -> run `oryon synth {root}`")
    return problems


def doctor(path: str | Path) -> list[str]:
    """Every problem of the dataset or input set at `path`, one line each with its fix."""
    path = Path(path)
    if not path.is_dir():
        raise OryonInputError(f"{path} is not a folder: give a dataset or a folder of anchor_*/query_* files")
    if any((path / f"{side}_rgb.png").exists() for side in SIDES):
        return check_inputs(path)
    return check_dataset(path)
