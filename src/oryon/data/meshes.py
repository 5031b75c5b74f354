"""Mesh preparation for BOP models: loading (OBJ textures resolved as the MTL names them), parts with
a texture or vertex colours, rotating / scaling / centring, baking vertex colours, surface samples
and writing the model files (``obj_XXXXXX.ply`` baked, ``obj_XXXXXX.glb`` textured)."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from oryon.data.bop import model_path
from oryon.errors import OryonInputError
from oryon.geometry import make_T
from oryon.io import write_bytes_atomic

logger = logging.getLogger(__name__)


def _downsize(img: Image.Image, max_px: int) -> Image.Image:
    if max(img.size) > max_px:
        s = max_px / max(img.size)
        img = img.resize((max(1, round(img.width * s)), max(1, round(img.height * s))), Image.BILINEAR)
    return img.convert("RGB") if img.mode not in ("RGB", "RGBA") else img


def normalise_parts(scene: trimesh.Scene, max_texture_px: int) -> list[trimesh.Trimesh]:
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


def fit_parts(parts: list[trimesh.Trimesh], R: np.ndarray, size_mm: np.ndarray | None, scale: float) -> None:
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


def bake_vertex_colours(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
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


def surface_samples(parts: list[trimesh.Trimesh], n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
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


def write_model_files(models_dir: Path, obj_id: int, parts: list[trimesh.Trimesh], baked: trimesh.Trimesh) -> None:
    ply = model_path(models_dir, obj_id)
    write_bytes_atomic(ply, trimesh.exchange.ply.export_ply(baked, vertex_normal=True))
    write_bytes_atomic(ply.with_suffix(".glb"), trimesh.Scene(parts).export(file_type="glb"))


def load_render_model(models_dir: str | Path, obj_id: int):
    """The textured model for RGB rendering (GLB if present, else the BOP PLY), in mm."""
    p = model_path(models_dir, obj_id)
    glb = p.with_suffix(".glb")
    if glb.is_file():
        return trimesh.load(glb, force="scene")
    if p.is_file():
        return trimesh.load(p, force="mesh", process=False)
    raise OryonInputError(f"missing model {p}")


class _AssetPackResolver(trimesh.resolvers.FilePathResolver):
    """Finds an OBJ's files as its MTL names them: the MTL relative to the OBJ, each texture relative
    to the MTL folder first (asset packs write ``map_Kd ../../textures/x.png``), then to the OBJ folder,
    then by file name in either; anywhere on disk (these are the user's own files). Names that cannot
    be found are recorded in `missing`."""

    def __init__(self, mesh_path: Path):
        super().__init__(str(mesh_path), allow_anywhere=True)
        self.mesh_dir = Path(mesh_path).resolve().parent
        self.mtl_dirs: list[Path] = []
        self.missing: list[str] = []

    def get(self, name: str) -> bytes:
        rel = Path(name.strip().replace("\\", "/"))  # Windows separators are common in asset packs
        folders = [*self.mtl_dirs, self.mesh_dir] if rel.suffix.lower() != ".mtl" else [self.mesh_dir]
        for candidate in [d / rel for d in folders] + [d / rel.name for d in folders]:
            if candidate.is_file():
                if rel.suffix.lower() == ".mtl":
                    self.mtl_dirs.append(candidate.resolve().parent)
                return candidate.read_bytes()
        self.missing.append(name.strip())
        raise FileNotFoundError(name)


def _has_texture(geometry) -> bool:
    mat = getattr(geometry.visual, "material", None)
    return mat is not None and (getattr(mat, "image", None) is not None
                                or getattr(mat, "baseColorTexture", None) is not None)


def load_user_mesh(path: str | Path) -> trimesh.Scene:
    """A user's mesh file as a scene; warns (logging) about texture images it names but that are not
    on disk, and when it has no texture image at all (it then renders with its plain colours)."""
    path = Path(path)
    resolver = _AssetPackResolver(path)
    try:
        scene = trimesh.load(path, force="scene", resolver=resolver)
    except Exception as err:  # trimesh raises many types for unreadable files
        raise OryonInputError(f"cannot read mesh {path}: {err}") from None
    if resolver.missing:
        logger.warning("%s: files named by the mesh or its material not found (looked beside the MTL and the "
                       "mesh): %s", path.name, ", ".join(sorted(set(resolver.missing))))
    if not any(_has_texture(g) for g in scene.geometry.values()):
        logger.warning("%s has no texture image: it is rendered with its material or vertex colours only, "
                       "which gives dense matching little to hold on to", path.name)
    return scene
