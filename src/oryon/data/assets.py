"""Object models for synthetic data: Sweet Home 3D catalog models and user meshes -> BOP models.

Each imported object becomes, in ``DATASET/models/``:

- ``obj_XXXXXX.ply``: the BOP model (mm, Z up, origin at the 3D box centre, vertex normals and vertex
  colours; textures are baked to vertex colours here) used for metrics, masks and GT matches;
- ``obj_XXXXXX.glb``: the same geometry with its textures kept (UVs + images), used to render RGB;
- an entry in ``models_info.json`` (diameter, box, symmetries) and in ``objects.json`` (name, category,
  description, synonyms, misleading description, licence, creator, source, split).

The jobs live beside this module: `catalog` (reading catalogs), `taxonomy` (categories, synonyms,
split), `descriptions` (colour words, prompt text), `symmetry`, `meshes` (loading, normalising,
writing) and `asset_cache`; this module puts them together.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from oryon.data import symmetry
from oryon.data.bop import compute_model_info, write_models_info
from oryon.data.catalog import (CATALOG_LICENCES, AssetConfig, config_fingerprint, load_catalog_parts,
                                miniature_entries, tabletop_entries)
from oryon.data.descriptions import describe, dominant_colours, is_patterned
from oryon.data.meshes import (bake_vertex_colours, fit_parts, load_user_mesh, normalise_parts, surface_samples,
                               write_model_files)
from oryon.data.taxonomy import CATEGORY_SYNONYMS, SYMMETRY_CANDIDATES, object_category, split_objects
from oryon.errors import OryonInputError
from oryon.io import read_json, write_json_atomic

logger = logging.getLogger(__name__)


@dataclass
class ObjectSource:
    """What is known about an object before its geometry is measured.

    description / misleading: prompt texts; None = written from the object's colours and size.
    symmetric_candidate: look for symmetries in its shape (names like "bowl", or the user said so).
    """

    name: str
    category: str
    licence: str
    creator: str
    source_catalog: str
    source_model: str
    synonyms: list[str] = field(default_factory=list)
    description: str | None = None
    misleading: str | None = None
    symmetric_candidate: bool = False


# Largest side (mm) of anything `add-object` accepts without --force: a 1 cm bead up to a 2 m chair.
PLAUSIBLE_SIZE_MM = (10.0, 2000.0)
# Units meshes commonly come in, as scale factors to mm, for the hint on an implausible size.
_UNIT_SCALES = (("metres", 1000.0), ("centimetres", 10.0), ("inches", 25.4), ("millimetres", 1.0))
# Size range (mm) a suggested unit should give: a tabletop object.
_TYPICAL_SIZE_MM = (20.0, 1000.0)


def object_record(parts: list[trimesh.Trimesh], baked: trimesh.Trimesh, source: ObjectSource) -> tuple[dict, dict]:
    """(models_info entry, objects.json entry) of one imported object (parts and baked mesh in mm)."""
    info = compute_model_info(baked.vertices)
    pts, cols = surface_samples(parts, symmetry.SAMPLES)
    if source.symmetric_candidate:
        info.update(symmetry.find_symmetries(pts, surface_samples(parts, symmetry.SAMPLES, seed=1)[0],
                                             info["diameter"]))
    size = np.array([info["size_x"], info["size_y"], info["size_z"]])
    colours = dominant_colours(cols)
    patterned = is_patterned(cols)
    auto_desc, auto_wrong = describe(source.name, size, colours, patterned)
    meta = {"name": source.name, "category": source.category, "description": source.description or auto_desc,
            "synonyms": list(source.synonyms), "misleading": source.misleading or auto_wrong, "colours": colours,
            "licence": source.licence, "creator": source.creator, "source_catalog": source.source_catalog,
            "source_model": source.source_model}
    return info, meta


def import_catalogs(models_dir: str | Path, config: AssetConfig = AssetConfig(), only=None,
                    progress: bool = False) -> dict[int, dict]:
    """Import all tabletop catalog models into `models_dir` (BOP models + models_info + objects.json).

    With ``config.scope == "all"`` the other usable models follow as training-only miniatures (ids after
    the tabletop ones, which keep their ids and split); a miniature of a held-out category, or named
    like a test object, is left out.
    Cached: when `models_dir` already holds an import made with the same config, nothing is redone.
    Args:
        only: optional iterable of source ids ("Scopia#123") or names ("Teapot") to import.
    Returns:
        objects.json content: obj_id -> metadata (with "split": "train" | "test").
    """
    models_dir = Path(models_dir)
    stamp = models_dir / "import.json"
    fp = config_fingerprint(config, only)
    if stamp.is_file() and read_json(stamp).get("fingerprint") == fp and (models_dir / "objects.json").is_file():
        return {int(k): v for k, v in read_json(models_dir / "objects.json").items()}
    tabletop = tabletop_entries(config)
    miniatures = miniature_entries(config) if config.scope == "all" else []
    if only:
        keys = set(only)
        tabletop, miniatures = ([e for e in entries if e.source_id in keys or e.name in keys]
                                for entries in (tabletop, miniatures))
    infos, objects = {}, {}

    def add(obj_id: int, e, category: str) -> dict | None:
        try:
            parts = load_catalog_parts(e, config.catalog_dir, config.max_texture_px)
        except Exception as err:  # a broken catalog model is skipped, not fatal
            logger.warning("skipping %s (%s): %s", e.source_id, e.name, err)
            return None
        baked = bake_vertex_colours(parts)
        info, meta = object_record(parts, baked, ObjectSource(
            e.name, category, CATALOG_LICENCES.get(e.catalog, "see catalog"), e.creator, e.catalog, e.model,
            synonyms=CATEGORY_SYNONYMS.get(category, []), symmetric_candidate=bool(SYMMETRY_CANDIDATES.search(e.name))))
        write_model_files(models_dir, obj_id, parts, baked)
        infos[obj_id], objects[obj_id] = info, meta
        return meta

    bar = _progress(len(tabletop) + len(miniatures), progress)
    for obj_id, e in enumerate(tabletop, start=1):
        add(obj_id, e, object_category(e.name))
        bar.update(1)
    # the split is made on the tabletop objects alone, so miniatures never move a test object
    for oid, s in split_objects(objects, config).items():
        objects[oid]["split"] = s
    test_names = {m["name"].casefold() for m in objects.values() if m["split"] == "test"}
    for obj_id, e in enumerate(miniatures, start=len(tabletop) + 1):
        bar.update(1)
        category = object_category(e.name, miniature=True)
        if category in config.heldout_categories or e.name.casefold() in test_names:
            continue
        meta = add(obj_id, e, category)
        if meta is not None:
            meta.update(split="train", miniature=True)
    bar.close()
    write_models_info(models_dir / "models_info.json", infos)
    write_json_atomic(models_dir / "objects.json", {str(k): v for k, v in sorted(objects.items())})
    write_json_atomic(stamp, {"fingerprint": fp, "n_objects": len(objects)})
    return objects


def _progress(total: int, on: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc="importing models", unit="model", disable=not on)


def _size_problem(extent_mm: float, scale_to_mm: float) -> str | None:
    """Why a mesh whose largest side is `extent_mm` (after scaling) is implausible, with the likely unit."""
    lo, hi = PLAUSIBLE_SIZE_MM
    if lo <= extent_mm <= hi:
        return None
    raw = extent_mm / scale_to_mm
    hint = next((f"; if the mesh is in {unit}, use --scale-to-mm {f:g} ({raw * f:.0f} mm)"
                 for unit, f in _UNIT_SCALES
                 if f != scale_to_mm and _TYPICAL_SIZE_MM[0] <= raw * f <= _TYPICAL_SIZE_MM[1]), "")
    return (f"the mesh is {extent_mm:.3g} mm across at --scale-to-mm {scale_to_mm:g}, outside "
            f"{lo:g}..{hi:g} mm{hint}; or add --force to keep this size")


def import_user_mesh(path: str | Path, name: str, description: str | None = None, scale_to_mm: float = 1.0,
                     models_dir: str | Path = "models", obj_id: int | None = None, category: str | None = None,
                     synonyms: tuple[str, ...] = (), misleading: str | None = None, licence: str = "user-provided",
                     creator: str = "user", split: str = "test", symmetric: bool = False,
                     force: bool = False, replace: bool = False) -> int:
    """Add a user mesh (OBJ / PLY / GLB / STL, ...) to a BOP models folder.

    The mesh is scaled by `scale_to_mm` (e.g. 1000 for metres), kept in its own orientation (Z should be
    up), and centred at its 3D box centre. OBJ textures are found as the MTL names them (relative to
    the MTL, wherever it is); a mesh without any texture gets a warning.
    force: accept a largest side outside PLAUSIBLE_SIZE_MM (else an input error names the likely unit).
    replace: overwrite the object of the same name (else a second object with a known name is refused).
    Returns the object id.
    """
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"mesh file not found: {path}")
    if not name or not name.strip():
        raise OryonInputError("an object name is required")
    if not scale_to_mm > 0:
        raise OryonInputError(f"scale_to_mm must be positive, got {scale_to_mm}")
    models_dir = Path(models_dir)
    info_path, obj_path = models_dir / "models_info.json", models_dir / "objects.json"
    infos = {int(k): v for k, v in read_json(info_path).items()} if info_path.is_file() else {}
    objects = {int(k): v for k, v in read_json(obj_path).items()} if obj_path.is_file() else {}
    same_name = [oid for oid, meta in sorted(objects.items())
                 if str(meta.get("name", "")).strip().casefold() == name.strip().casefold()]
    if same_name and not replace:
        raise OryonInputError(f"{models_dir} already has an object named {name!r} (object {same_name[0]}): "
                              "add --replace to overwrite it, or choose another --name")
    parts = normalise_parts(load_user_mesh(path), AssetConfig.max_texture_px)
    fit_parts(parts, np.eye(3), None, float(scale_to_mm))
    extent = float(np.max(np.max([p.bounds[1] for p in parts], 0) - np.min([p.bounds[0] for p in parts], 0)))
    problem = _size_problem(extent, float(scale_to_mm))
    if problem and not force:
        raise OryonInputError(problem)
    if problem:
        logger.warning("%s (kept: --force)", problem.split("; or add --force")[0])
    if obj_id is None:
        obj_id = same_name[0] if same_name else max([0, *infos, *objects]) + 1
    category = category or object_category(name)
    baked = bake_vertex_colours(parts)
    info, meta = object_record(parts, baked, ObjectSource(
        name, category, licence, creator, "user", str(path), synonyms=list(synonyms or CATEGORY_SYNONYMS.get(category, [])),
        description=description, misleading=misleading, symmetric_candidate=symmetric))
    meta["split"] = split
    write_model_files(models_dir, obj_id, parts, baked)
    infos[obj_id], objects[obj_id] = info, meta
    write_models_info(info_path, infos)
    write_json_atomic(obj_path, {str(k): v for k, v in sorted(objects.items())})
    return obj_id
