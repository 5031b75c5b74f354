"""Sweet Home 3D furniture catalogs (Debian ``sweethome3d-furniture``): parsing and loading models.

Catalogs (``.sh3f``) are zip archives with ``PluginFurnitureCatalog.properties`` (Java properties:
``name#i``, ``category#i``, ``width#i`` / ``depth#i`` / ``height#i`` in cm, ``model#i``, ``creator#i``,
optional ``modelRotation#i``) and OBJ / MTL / image files. Models are Y-up; each is rotated to Z-up
and scaled to the catalog's width (x) / depth (y) / height (z).
"""
from __future__ import annotations

import hashlib
import json
import re
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from oryon.data.meshes import fit_parts, normalise_parts
from oryon.errors import OryonInputError

CATALOG_DIR = Path("/usr/share/sweethome3d/furniture")
# Sweet Home 3D (x right, y up, z front) -> BOP (x right, y back, z up): +90 deg about x
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# Fixtures that are tabletop-sized but mounted on walls or ceilings, or paper-thin.
_EXCLUDE = re.compile(r"\b(wall|plug|switch|socket|intercom|entry|smoke|sign|ceiling|porch|faucet|bill|"
                      r"dispenser|ring)\b", re.I)

CATALOG_LICENCES = {
    "BlendSwap-CC-0": "CC0 1.0 (public domain), Blend Swap",
    "BlendSwap-CC-BY": "CC-BY 3.0, Blend Swap",
    "KatorLegaz": "CC-BY 3.0 US, Andrew Kator & Jennifer Legaz",
    "Scopia": "CC-BY 3.0 Unported, eTeks and Scopia Visual Interfaces Systems",
    "Reallusion": "CC-BY 3.0 US, Reallusion",
}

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
    # "all": also every other usable model (furniture, vehicles, ...) as a training-only miniature,
    # for more names and shapes to learn grounding from; test objects and categories are unchanged.
    scope: str = "tabletop"
    miniature_size_cm: tuple[float, float] = (10.0, 35.0)  # largest side of a miniature, by a hash of its model

    def __post_init__(self) -> None:
        if self.scope not in SCOPES:
            raise OryonInputError(f"objects must be one of {', '.join(SCOPES)}, got {self.scope!r}")

    def identity(self) -> dict:
        """The settings an import depends on; the miniature settings only where they are used, so a
        tabletop import keeps the identity (cache folder, dataset stamps) it had before they existed."""
        d = asdict(self)
        if self.scope == "tabletop":
            del d["scope"], d["miniature_size_cm"]
        return d


SCOPES = ("tabletop", "all")
# Catalog sections of no object use: architecture, not furniture.
_NOT_OBJECTS = {"Staircases", "Doors and windows"}


def config_fingerprint(config: AssetConfig, only) -> str:
    """Short hash of an import's settings (the config and the `only` filter): names its cache and stamp."""
    d = config.identity()
    d["only"] = sorted(only) if only else None
    d["version"] = 1
    return hashlib.md5(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]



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


def parse_properties(text: str) -> dict[str, str]:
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
        props = parse_properties(z.read("PluginFurnitureCatalog.properties").decode("latin-1"))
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


def _catalog_entries(config: AssetConfig) -> list[CatalogEntry]:
    paths = sorted(Path(config.catalog_dir).glob("*.sh3f"))
    if not paths:
        raise OryonInputError(f"no Sweet Home 3D catalogs (*.sh3f) in {config.catalog_dir}")
    return [e for p in paths for e in read_catalog(p)]


def _usable(dims_cm, config: AssetConfig) -> bool:
    small, middle, _ = sorted(dims_cm)
    return middle >= config.min_middle_cm and small >= config.min_thickness_cm


def tabletop_entries(config: AssetConfig = AssetConfig()) -> list[CatalogEntry]:
    """Catalog entries that fit on a table (sorted by catalog and index, i.e. deterministic)."""
    return [e for e in _catalog_entries(config)
            if max(e.width, e.depth, e.height) <= config.max_size_cm
            and _usable((e.width, e.depth, e.height), config) and not _EXCLUDE.search(e.name)]


def miniature_entries(config: AssetConfig = AssetConfig()) -> list[CatalogEntry]:
    """The other usable entries (too large for a table), uniformly rescaled to a largest side in
    `config.miniature_size_cm`, picked by a hash of the model so that it is the same in every import."""
    lo, hi = config.miniature_size_cm
    out = []
    for e in _catalog_entries(config):
        dims = np.array([e.width, e.depth, e.height])
        if dims.max() <= config.max_size_cm or e.category in _NOT_OBJECTS or _EXCLUDE.search(e.name):
            continue
        u = int(hashlib.md5(e.model.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF
        w, d, h = dims * (lo + u * (hi - lo)) / dims.max()
        if _usable((w, d, h), config):
            out.append(CatalogEntry(**{**asdict(e), "width": w, "depth": d, "height": h}))
    return out


def load_catalog_parts(entry: CatalogEntry, catalog_dir: str | Path, max_texture_px: int = 1024
                       ) -> list[trimesh.Trimesh]:
    """A catalog model as parts in mm, Z up, scaled to the catalog size, box centre at the origin."""
    folder = str(Path(entry.model).parent)
    with zipfile.ZipFile(Path(catalog_dir) / f"{entry.catalog}.sh3f") as z, tempfile.TemporaryDirectory() as tmp:
        members = [m for m in z.namelist() if m.startswith(folder + "/") or m == entry.model]
        z.extractall(tmp, members)
        scene = trimesh.load(Path(tmp) / entry.model, force="scene")
        parts = normalise_parts(scene, max_texture_px)
    R = _Y_UP_TO_Z_UP @ (entry.rotation if entry.rotation is not None else np.eye(3))
    fit_parts(parts, R, np.array([entry.width, entry.depth, entry.height]) * 10.0, 1.0)
    return parts
