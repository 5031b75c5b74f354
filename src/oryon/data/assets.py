"""Object models for synthetic data: Sweet Home 3D furniture catalogs and user meshes -> BOP models.

Each imported object becomes, in ``DATASET/models/``:

- ``obj_XXXXXX.ply``: the BOP model (mm, Z up, origin at the 3D box centre, vertex normals and vertex
  colours; textures are baked to vertex colours here) used for metrics, masks and GT matches;
- ``obj_XXXXXX.glb``: the same geometry with its textures kept (UVs + images), used to render RGB;
- an entry in ``models_info.json`` (diameter, box, symmetries) and in ``objects.json`` (name, category,
  description, synonyms, misleading description, licence, creator, source, split).

Sweet Home 3D catalogs (``.sh3f``) are zip archives with ``PluginFurnitureCatalog.properties`` (Java
properties: ``name#i``, ``category#i``, ``width#i`` / ``depth#i`` / ``height#i`` in cm, ``model#i``,
``creator#i``, optional ``modelRotation#i``) and OBJ / MTL / image files. Models are Y-up; each is rotated
to Z-up and scaled to the catalog's width (x) / depth (y) / height (z).
"""
from __future__ import annotations

import colorsys
import hashlib
import json
import re
import shutil
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from oryon.data.bop import compute_model_info, model_path, write_models_info
from oryon.errors import OryonInputError
from oryon.geometry import axis_angle_to_R, make_T
from oryon.io import read_json, write_bytes_atomic, write_json_atomic

CATALOG_DIR = Path("/usr/share/sweethome3d/furniture")
# Sweet Home 3D (x right, y up, z front) -> BOP (x right, y back, z up): +90 deg about x
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# Fixtures that are tabletop-sized but mounted on walls or ceilings, or paper-thin.
_EXCLUDE = re.compile(r"\b(wall|plug|switch|socket|intercom|entry|smoke|sign|ceiling|porch|faucet|bill|"
                      r"dispenser|ring)\b", re.I)

# name keyword -> object category (first match wins); the catalog's own "category" is a room.
_CATEGORIES: list[tuple[str, str]] = [
    (r"kettle|boiler|teapot|creamer|coffee press", "kettle"),
    (r"bottle|flacon|oil servers", "bottle"),
    (r"\bmug\b|\bcup\b(?! cake)", "cup"),
    (r"glass(?!es)", "glass"),
    (r"plate|tray", "plate"),
    (r"bowl|pottery|sugar|ashtray|hashtray", "bowl"),
    (r"vase|jar|cosmetics pot|candle", "vase"),
    (r"milk", "carton"),
    (r"butter|bread|cake|hot dog|hamburger|apples|fries|steak|chicken", "food"),
    (r"mixer|brewer|coffee maker|toaster|sandwich|cooker|grill|scale|squeezer|pan\b", "kitchen appliance"),
    (r"radio|speaker|mp3|headphones", "audio device"),
    (r"phone", "phone"),
    (r"laptop|ibook|tablet", "computer"),
    (r"camera|cctv", "camera"),
    (r"remote|joystick|playstation", "game controller"),
    (r"biplane|teddy|toy|car model|train|doll|rubik|puzzle|chess|card game", "toy"),
    (r"ball\b|bat\b", "sports equipment"),
    (r"slippers|bootie|sneakers|shoes|mocassin", "shoe"),
    (r"cap\b|helmet|glove|sock", "clothing"),
    (r"bag|backpack|briefcase", "bag"),
    (r"scissors|drill|hammer|screwdriver|tape|stapler|\block|keys|flashlight", "tool"),
    (r"ruler|marker|pencil|penbox|calendar|book|newspaper", "stationery"),
    (r"fork|knife|spoon", "cutlery"),
    (r"plant|cactus|bamboo|tree", "plant"),
    (r"lamp|lantern", "lamp"),
    (r"comb|lip stick|brush|sponge|soap|towel|potty", "toiletry"),
    (r"clock|watch|thermometer", "clock"),
]
_SYNONYMS: dict[str, list[str]] = {
    "cup": ["mug", "coffee cup"], "bottle": ["flask"], "glass": ["tumbler", "drinking glass"],
    "plate": ["dish"], "bowl": ["basin"], "kettle": ["teapot", "pot"], "vase": ["jar", "pot"],
    "phone": ["telephone"], "computer": ["notebook computer", "laptop computer"], "shoe": ["footwear"],
    "toy": ["plaything"], "bag": ["case"], "audio device": ["speaker", "stereo"], "camera": ["photo camera"],
    "lamp": ["light"], "cutlery": ["silverware"], "plant": ["potted plant", "houseplant"],
    "carton": ["milk carton", "box"], "clock": ["timepiece"], "sports equipment": ["ball"],
}
# Names whose shape may be rotationally symmetric about the vertical axis (checked on the geometry).
_SYMMETRY_CANDIDATES = re.compile(r"bottle|flacon|can\b|cup\b|mug|bowl|plate|glass(?!es)|vase|jar|pot\b|"
                                  r"pottery|sugar|ashtray|hashtray|candle|shaker|lip stick|ball|tray|dustbin", re.I)
_LICENCES = {
    "BlendSwap-CC-0": "CC0 1.0 (public domain), Blend Swap",
    "BlendSwap-CC-BY": "CC-BY 3.0, Blend Swap",
    "KatorLegaz": "CC-BY 3.0 US, Andrew Kator & Jennifer Legaz",
    "Scopia": "CC-BY 3.0 Unported, eTeks and Scopia Visual Interfaces Systems",
    "Reallusion": "CC-BY 3.0 US, Reallusion",
}
_COLOUR_WORDS = ["white", "black", "grey", "red", "orange", "yellow", "green", "blue", "purple", "pink",
                 "brown", "beige"]


@dataclass
class AssetConfig:
    """Which catalog models count as tabletop objects and how objects are split into train / test."""

    catalog_dir: str = str(CATALOG_DIR)
    max_size_cm: float = 40.0          # largest dimension
    min_middle_cm: float = 3.0         # second-largest dimension (drops pencils, knives, rings)
    min_thickness_cm: float = 0.3      # smallest dimension (drops paper-thin models)
    max_texture_px: int = 1024         # textures are downsized to keep renders fast
    heldout_categories: tuple[str, ...] = ("kettle", "shoe", "camera", "plant")
    test_every: int = 4                # besides held-out categories, ~1 in test_every objects is a test object


@dataclass
class CatalogEntry:
    """One piece of furniture of a Sweet Home 3D catalog (sizes in cm)."""

    catalog: str
    index: int
    name: str
    category: str
    width: float
    depth: float
    height: float
    model: str
    creator: str
    rotation: np.ndarray | None = None
    tags: list[str] = field(default_factory=list)

    @property
    def source_id(self) -> str:
        return f"{self.catalog}#{self.index}"


# ---------------------------------------------------------------- catalog reading
def _parse_properties(text: str) -> dict[str, str]:
    """Java .properties (ISO-8859-1 with \\uXXXX escapes) -> dict."""
    out = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line[0] in "#!" or "=" not in line:
            continue
        k, v = line.split("=", 1)
        out[k.strip()] = re.sub(r"\\u([0-9a-fA-F]{4})", lambda m: chr(int(m.group(1), 16)), v.strip())
    return out


def read_catalog(path: str | Path) -> list[CatalogEntry]:
    """All entries of one .sh3f catalog."""
    with zipfile.ZipFile(path) as z:
        props = _parse_properties(z.read("PluginFurnitureCatalog.properties").decode("latin-1"))
    catalog = Path(path).stem
    entries = []
    for i in sorted({int(k.split("#")[1]) for k in props if k.startswith("name#")}):
        g = lambda key, d=None: props.get(f"{key}#{i}", d)  # noqa: E731
        if g("doorOrWindow") == "true" or g("model") is None:
            continue
        rot = g("modelRotation")
        entries.append(CatalogEntry(
            catalog=catalog, index=i, name=g("name"), category=g("category", ""),
            width=float(g("width")), depth=float(g("depth")), height=float(g("height")),
            model=g("model").lstrip("/"), creator=g("creator", "unknown"),
            rotation=None if rot is None else np.array(rot.split(), dtype=np.float64).reshape(3, 3),
            tags=[t.strip() for t in g("tags", "").split(",") if t.strip()],
        ))
    return entries


def object_category(name: str) -> str:
    for pattern, cat in _CATEGORIES:
        if re.search(pattern, name, re.I):
            return cat
    return "household object"


def tabletop_entries(config: AssetConfig = AssetConfig()) -> list[CatalogEntry]:
    """Catalog entries that fit on a table (sorted by catalog and index, i.e. deterministic)."""
    paths = sorted(Path(config.catalog_dir).glob("*.sh3f"))
    if not paths:
        raise OryonInputError(f"no Sweet Home 3D catalogs (*.sh3f) in {config.catalog_dir}")
    out = []
    for p in paths:
        for e in read_catalog(p):
            dims = sorted((e.width, e.depth, e.height))
            if (dims[2] <= config.max_size_cm and dims[1] >= config.min_middle_cm
                    and dims[0] >= config.min_thickness_cm and not _EXCLUDE.search(e.name)):
                out.append(e)
    return out


# ---------------------------------------------------------------- geometry + appearance
def _downsize(img: Image.Image, max_px: int) -> Image.Image:
    if max(img.size) > max_px:
        s = max_px / max(img.size)
        img = img.resize((max(1, round(img.width * s)), max(1, round(img.height * s))), Image.BILINEAR)
    return img.convert("RGB") if img.mode not in ("RGB", "RGBA") else img


def _normalise_parts(scene: trimesh.Scene, max_texture_px: int) -> list[trimesh.Trimesh]:
    """Scene parts with either a texture image (kept) or a plain colour (turned into vertex colours)."""
    parts = []
    for part in scene.dump(concatenate=False):
        if not isinstance(part, trimesh.Trimesh) or len(part.faces) == 0:
            continue
        vis = part.visual
        mat = getattr(vis, "material", None)
        img = None if mat is None else getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
        if isinstance(vis, trimesh.visual.TextureVisuals) and img is not None and vis.uv is not None:
            mat = trimesh.visual.material.SimpleMaterial(image=_downsize(img, max_texture_px),
                                                         diffuse=[255, 255, 255, 255])
            part.visual = trimesh.visual.TextureVisuals(uv=vis.uv, material=mat)
        elif getattr(vis, "kind", None) != "vertex":  # per-vertex colours (user PLYs) are kept as they are
            color = mat.main_color if mat is not None else getattr(vis, "main_color", [180, 180, 180, 255])
            rgba = np.r_[np.asarray(color)[:3], 255].astype(np.uint8)
            part.visual = trimesh.visual.ColorVisuals(part, vertex_colors=np.tile(rgba, (len(part.vertices), 1)))
        parts.append(part)
    if not parts:
        raise OryonInputError("the mesh has no faces")
    return parts


def _fit_parts(parts: list[trimesh.Trimesh], R: np.ndarray, size_mm: np.ndarray | None, scale: float) -> None:
    """Rotate parts by R, scale (per axis to `size_mm`, or uniformly by `scale`), centre the 3D box at 0."""
    for p in parts:
        p.apply_transform(make_T(R, np.zeros(3)))
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    ext = hi - lo
    if size_mm is None:
        s = np.full(3, scale)
    else:
        s = np.where(ext > 1e-9, np.asarray(size_mm) / np.maximum(ext, 1e-9), 1.0)
    S = np.diag(np.r_[s, 1.0])
    S[:3, 3] = -s * (lo + hi) / 2
    for p in parts:
        p.apply_transform(S)


def _baked(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh with vertex colours (textures sampled at the vertices' UVs) and normals."""
    colored = []
    for p in parts:
        q = p.copy()
        if isinstance(q.visual, trimesh.visual.TextureVisuals):
            q.visual = q.visual.to_color()
        colored.append(q)
    mesh = trimesh.util.concatenate(colored)
    mesh.vertex_normals  # noqa: B018  computed now so the PLY carries them
    return mesh


def _surface_samples(parts: list[trimesh.Trimesh], n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points and (n, 3) uint8 colours sampled uniformly on the parts' surface (textures included)."""
    areas = np.array([p.area for p in parts])
    counts = np.random.default_rng(seed).multinomial(n, areas / areas.sum())
    pts, cols = [], []
    for p, c in zip(parts, counts):
        if c == 0:
            continue
        if isinstance(p.visual, trimesh.visual.TextureVisuals):
            x, _, col = trimesh.sample.sample_surface(p, c, sample_color=True, seed=seed)
        else:
            x, fi = trimesh.sample.sample_surface(p, c, seed=seed)
            col = p.visual.face_colors[fi]
        pts.append(np.asarray(x))
        cols.append(np.asarray(col)[:, :3])
    return np.concatenate(pts), np.concatenate(cols).astype(np.uint8)


def colour_name(rgb: np.ndarray) -> str:
    """Basic colour word of one (3,) uint8 RGB colour (HSV rules)."""
    h, s, v = colorsys.rgb_to_hsv(*(np.asarray(rgb, dtype=np.float64) / 255.0))
    h *= 360
    if v < 0.18:
        return "black"
    if s < 0.15:
        return "white" if v > 0.78 else "grey"
    if 15 <= h < 70 and s < 0.35 and v > 0.7:
        return "beige"
    if 10 <= h < 45 and v < 0.6:
        return "brown"
    for hi, name in ((12, "red"), (40, "orange"), (70, "yellow"), (165, "green"), (255, "blue"), (290, "purple"),
                     (340, "pink"), (361, "red")):
        if h < hi:
            return name
    return "red"


def dominant_colours(colours: np.ndarray, min_share: float = 0.2, k: int = 2) -> list[str]:
    """Up to k colour words covering at least `min_share` of (N, 3) surface colour samples."""
    names = [colour_name(c) for c in colours]
    words, counts = np.unique(names, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    top = [words[i] for i in order if counts[i] >= min_share * len(names)][:k]
    return top or [words[order[0]]]


def describe(name: str, size_mm: np.ndarray, colours: list[str], patterned: bool) -> tuple[str, str]:
    """(description, misleading description): colour + size / shape words + name, and a wrong version."""
    w, d, h = size_mm
    diameter = float(np.linalg.norm(size_mm))
    size = "small" if diameter < 120 else "large" if diameter > 350 else ""
    shape = "tall" if h > 1.8 * max(w, d) else "flat" if h < 0.2 * min(w, d) else ""
    colour = " and ".join(colours)
    desc = " ".join(x for x in (size, colour, "patterned" if patterned else "", shape, name.lower()) if x)
    # misleading: same name, the opposite size and colours the object does not have
    digest = int(hashlib.md5(name.encode()).hexdigest(), 16)
    wrong = [c for c in _COLOUR_WORDS if c not in colours and not ({c, *colours} <= {"white", "grey", "beige"})]
    wrong_colour = wrong[digest % len(wrong)]
    wrong_size = "large" if size != "large" else "small"
    wrong_shape = "flat" if shape == "tall" else "tall" if shape == "flat" else ""
    return desc, " ".join(x for x in (wrong_size, wrong_colour, wrong_shape, name.lower()) if x)


def find_symmetries(points: np.ndarray, points_b: np.ndarray, diameter: float) -> dict:
    """BOP symmetry fields of a shape from two independent (N, 3) surface samples (mm, box centre at 0).

    A rotation R is a symmetry when the 98th-percentile gap from R(points_b) to `points` is no larger than
    the gap between the two unrotated samples (x1.5 + 0.2 % of the diameter), i.e. the surface maps onto itself.
    Continuous about z when rotations by 30..330 deg all are; otherwise the 180 deg turns about x / y / z
    that are.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    gap = lambda R: np.quantile(tree.query(points_b @ R.T)[0], 0.98)  # noqa: E731  a handle breaks it
    thr = 1.5 * gap(np.eye(3)) + 0.002 * diameter
    is_sym = lambda R: gap(R) <= thr  # noqa: E731
    z = np.array([0.0, 0.0, 1.0])
    if all(is_sym(axis_angle_to_R(z, np.radians(a))) for a in range(30, 360, 30)):
        return {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    syms = [make_T(R, np.zeros(3)).reshape(-1).tolist()
            for R in (axis_angle_to_R(a, np.pi) for a in np.eye(3)) if is_sym(R)]
    return {"symmetries_discrete": syms} if syms else {}


# ---------------------------------------------------------------- writing models
def _write_model(models_dir: Path, obj_id: int, parts: list[trimesh.Trimesh], baked: trimesh.Trimesh) -> None:
    ply = model_path(models_dir, obj_id)
    write_bytes_atomic(ply, trimesh.exchange.ply.export_ply(baked, vertex_normal=True))
    write_bytes_atomic(ply.with_suffix(".glb"), trimesh.Scene(parts).export(file_type="glb"))


def _object_record(parts, baked, name, category, synonyms, description, misleading, licence, creator,
                   source_catalog, source_model, symmetric_candidate: bool) -> tuple[dict, dict]:
    """(models_info entry, objects.json entry) of one imported object."""
    info = compute_model_info(baked.vertices)
    pts, cols = _surface_samples(parts, 4000)
    if symmetric_candidate:
        info.update(find_symmetries(pts, _surface_samples(parts, 4000, seed=1)[0], info["diameter"]))
    size = np.array([info["size_x"], info["size_y"], info["size_z"]])
    colours = dominant_colours(cols)
    patterned = len(dominant_colours(cols, min_share=0.03, k=5)) >= 3
    auto_desc, auto_wrong = describe(name, size, colours, patterned)
    meta = {"name": name, "category": category, "description": description or auto_desc,
            "synonyms": list(synonyms), "misleading": misleading or auto_wrong, "colours": colours,
            "licence": licence, "creator": creator, "source_catalog": source_catalog, "source_model": source_model}
    return info, meta


def load_catalog_parts(entry: CatalogEntry, catalog_dir: str | Path, max_texture_px: int = 1024
                       ) -> list[trimesh.Trimesh]:
    """A catalog model as parts in mm, Z up, scaled to the catalog size, box centre at the origin."""
    folder = str(Path(entry.model).parent)
    with zipfile.ZipFile(Path(catalog_dir) / f"{entry.catalog}.sh3f") as z, tempfile.TemporaryDirectory() as tmp:
        members = [m for m in z.namelist() if m.startswith(folder + "/") or m == entry.model]
        z.extractall(tmp, members)
        scene = trimesh.load(Path(tmp) / entry.model, force="scene")
        parts = _normalise_parts(scene, max_texture_px)
    R = _Y_UP_TO_Z_UP @ (entry.rotation if entry.rotation is not None else np.eye(3))
    _fit_parts(parts, R, np.array([entry.width, entry.depth, entry.height]) * 10.0, 1.0)
    return parts


def split_objects(objects: dict[int, dict], config: AssetConfig = AssetConfig()) -> dict[int, str]:
    """Deterministic train / test split: held-out categories are test only; of the other categories,
    about 1 in `test_every` objects (by a hash of the source model) is a test object, keeping >= 1 in train."""
    split = {}
    by_cat: dict[str, list[int]] = {}
    for oid, meta in sorted(objects.items()):
        by_cat.setdefault(meta["category"], []).append(oid)
    for cat, ids in sorted(by_cat.items()):
        if cat in config.heldout_categories:
            split.update({i: "test" for i in ids})
            continue
        ranked = sorted(ids, key=lambda i: hashlib.md5(objects[i]["source_model"].encode()).hexdigest())
        n_test = len(ids) // config.test_every
        split.update({i: ("test" if r < n_test else "train") for r, i in enumerate(ranked)})
    return split


def _fingerprint(config: AssetConfig, only) -> str:
    d = asdict(config)
    d["only"] = sorted(only) if only else None
    d["version"] = 1
    return hashlib.md5(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def import_catalogs(models_dir: str | Path, config: AssetConfig = AssetConfig(), only=None,
                    progress: bool = False) -> dict[int, dict]:
    """Import all tabletop catalog models into `models_dir` (BOP models + models_info + objects.json).

    Cached: when `models_dir` already holds an import made with the same config, nothing is redone.
    Args:
        only: optional iterable of source ids ("Scopia#123") or names ("Teapot") to import.
    Returns:
        objects.json content: obj_id -> metadata (with "split": "train" | "test").
    """
    models_dir = Path(models_dir)
    stamp = models_dir / "import.json"
    fp = _fingerprint(config, only)
    if stamp.is_file() and read_json(stamp).get("fingerprint") == fp and (models_dir / "objects.json").is_file():
        return {int(k): v for k, v in read_json(models_dir / "objects.json").items()}
    entries = tabletop_entries(config)
    if only:
        keys = set(only)
        entries = [e for e in entries if e.source_id in keys or e.name in keys]
    infos, objects = {}, {}
    it = entries
    if progress:
        from tqdm import tqdm
        it = tqdm(entries, desc="importing models", unit="model")
    for obj_id, e in enumerate(it, start=1):
        try:
            parts = load_catalog_parts(e, config.catalog_dir, config.max_texture_px)
        except Exception as err:  # a broken catalog model is skipped, not fatal
            print(f"skipping {e.source_id} ({e.name}): {err}")
            continue
        category = object_category(e.name)
        baked = _baked(parts)
        info, meta = _object_record(
            parts, baked, e.name, category, _SYNONYMS.get(category, []), None, None,
            _LICENCES.get(e.catalog, "see catalog"), e.creator, e.catalog, e.model,
            bool(_SYMMETRY_CANDIDATES.search(e.name)))
        _write_model(models_dir, obj_id, parts, baked)
        infos[obj_id], objects[obj_id] = info, meta
    for oid, s in split_objects(objects, config).items():
        objects[oid]["split"] = s
    write_models_info(models_dir / "models_info.json", infos)
    write_json_atomic(models_dir / "objects.json", {str(k): v for k, v in sorted(objects.items())})
    write_json_atomic(stamp, {"fingerprint": fp, "n_objects": len(objects)})
    return objects


def import_user_mesh(path: str | Path, name: str, description: str | None = None, scale_to_mm: float = 1.0,
                     models_dir: str | Path = "models", obj_id: int | None = None, category: str | None = None,
                     synonyms: tuple[str, ...] = (), misleading: str | None = None, licence: str = "user-provided",
                     creator: str = "user", split: str = "test", symmetric: bool = False) -> int:
    """Add a user mesh (OBJ / PLY / GLB / STL, ...) to a BOP models folder.

    The mesh is scaled by `scale_to_mm` (e.g. 1000 for metres), kept in its own orientation (Z should be
    up), and centred at its 3D box centre. Returns the new object id.
    """
    path = Path(path)
    if not path.is_file():
        raise OryonInputError(f"mesh file not found: {path}")
    if not name or not name.strip():
        raise OryonInputError("an object name is required")
    if not scale_to_mm > 0:
        raise OryonInputError(f"scale_to_mm must be positive, got {scale_to_mm}")
    try:
        scene = trimesh.load(path, force="scene")
    except Exception as err:
        raise OryonInputError(f"cannot read mesh {path}: {err}") from None
    parts = _normalise_parts(scene, AssetConfig.max_texture_px)
    _fit_parts(parts, np.eye(3), None, float(scale_to_mm))
    models_dir = Path(models_dir)
    info_path, obj_path = models_dir / "models_info.json", models_dir / "objects.json"
    infos = {int(k): v for k, v in read_json(info_path).items()} if info_path.is_file() else {}
    objects = {int(k): v for k, v in read_json(obj_path).items()} if obj_path.is_file() else {}
    obj_id = obj_id if obj_id is not None else max([0, *infos, *objects]) + 1
    category = category or object_category(name)
    baked = _baked(parts)
    info, meta = _object_record(parts, baked, name, category, synonyms or _SYNONYMS.get(category, []), description,
                                misleading, licence, creator, "user", str(path), symmetric)
    meta["split"] = split
    _write_model(models_dir, obj_id, parts, baked)
    infos[obj_id], objects[obj_id] = info, meta
    write_models_info(info_path, infos)
    write_json_atomic(obj_path, {str(k): v for k, v in sorted(objects.items())})
    return obj_id


def load_render_model(models_dir: str | Path, obj_id: int):
    """The textured model for RGB rendering (GLB if present, else the BOP PLY), in mm."""
    p = model_path(models_dir, obj_id)
    glb = p.with_suffix(".glb")
    if glb.is_file():
        return trimesh.load(glb, force="scene")
    if p.is_file():
        return trimesh.load(p, force="mesh", process=False)
    raise OryonInputError(f"missing model {p}")


def copy_models(src: str | Path, dst: str | Path) -> None:
    """Copy an imported models folder (hard links where possible) into a dataset."""
    src, dst = Path(src), Path(dst)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, copy_function=_link_or_copy)
    if dst.exists():
        shutil.rmtree(dst)
    tmp.replace(dst)


def _link_or_copy(a, b):
    try:
        Path(b).hardlink_to(a)
    except OSError:
        shutil.copy2(a, b)


def cache_dir() -> Path:
    """Where imported catalogs are cached ($ORYON_CACHE, default ~/.cache/oryon)."""
    import os

    return Path(os.environ.get("ORYON_CACHE", Path.home() / ".cache" / "oryon"))


def cached_catalog_models(config: AssetConfig = AssetConfig(), progress: bool = False) -> Path:
    """Import the catalogs once per config into the cache; returns the cached models folder."""
    folder = cache_dir() / f"sh3d-models-{_fingerprint(config, None)}"
    import_catalogs(folder, config, progress=progress)
    return folder
