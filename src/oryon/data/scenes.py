"""Tabletop scene generator: objects resting on a textured table in a room, varied lights and cameras.

World frame: table top at z = 0 (mm), Z up. Each scene has one layout and lighting and several
camera views; everything about a scene is a function of its seed.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh
from PIL import Image

from oryon.data.rendering import Light, Renderer, object_masks
from oryon.geometry import axis_angle_to_R, invert_T, look_at, make_K, make_T
from oryon.settings import setting, validate_settings


@dataclass
class SynthConfig:
    """Synthetic tabletop data settings (images 640 x 480 like REAL275 / Toyota-Light).

    The paper trains on ShapeNet6D; the pair rules (different scenes, >= 100 GT matches within 2 mm for
    training) are the paper's, the scene ranges are ours.
    """

    width: int = setting(640, ge=32)
    height: int = setting(480, ge=32)
    focal_px: tuple[float, float] = setting((570.0, 620.0), gt=0.0, ordered=True)  # at 640 px width, scaled with `width`
    views_per_scene: int = setting(8, ge=2)
    objects_per_scene: tuple[int, int] = setting((3, 7), ge=1, ordered=True)
    cam_distance_mm: tuple[float, float] = setting((400.0, 1000.0), gt=0.0, ordered=True)
    cam_elevation_deg: tuple[float, float] = setting((15.0, 75.0), ge=0.0, le=90.0, ordered=True)
    cam_roll_deg: float = setting(5.0, ge=0.0, le=180.0)
    layout_radius_mm: float = setting(260.0, gt=0.0)  # objects are placed within this disc around the table centre
    min_gap_mm: float = setting(8.0, ge=0.0)            # between object footprints
    table_size_mm: tuple[float, float] = setting((1600.0, 1000.0), gt=0.0)
    room_half_mm: float = setting(2000.0, gt=0.0)
    texture_px: int = setting(512, ge=8)
    shadows: bool = True
    mask_tol_mm: float = setting(1.0, gt=0.0)           # |object depth - scene depth| below this = visible
    depth_noise: bool = False              # sensor-like noise and holes (off: exact GT depth)
    depth_noise_std_mm: float = setting(4.0, ge=0.0)    # at 1 m, grows with z^2 (consumer RGB-D sensors: a few mm at 1 m)
    depth_hole_fraction: float = setting(0.01, ge=0.0, lt=1.0)
    pairs_per_scene: int = setting(8, ge=1)             # scenes rendered ~ n_pairs / pairs_per_scene (at least min_scenes)
    min_scenes: int = setting(4, ge=2)
    min_matches_train: int = setting(100, ge=0)         # paper: training pairs need >= 100 GT matches
    min_matches_test: int = setting(0, ge=0)
    min_visib_fract: float = setting(0.3, ge=0.0, le=1.0)
    min_px_visib: int = setting(300, ge=0)              # at 640 x 480, scaled with the image area
    # training data only: distractors the prompt must tell apart, and ShapeNet6D-like images
    same_category_prob: float = setting(0.0, ge=0.0, le=1.0)  # a scene adds a same-category sibling of its objects
    floating_share: float = setting(0.0, ge=0.0, le=1.0)      # scenes of objects floating in any orientation, no table

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass
class SceneView:
    """One rendered image of a scene with its annotations (BOP fields)."""

    rgb: np.ndarray                 # (H, W, 3) uint8
    depth: np.ndarray               # (H, W) float32 mm
    K: np.ndarray                   # (3, 3)
    T_w2c: np.ndarray               # (4, 4)
    gts: list[dict]                 # [{"obj_id", "T_m2c"}]
    masks: list[np.ndarray] = field(default_factory=list)
    masks_visib: list[np.ndarray] = field(default_factory=list)


# ---------------------------------------------------------------- procedural textures
def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) noise in [0, 1]: a random grid of `cells` x `cells` upsampled smoothly."""
    g = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _fractal(rng, size: int, octaves=(4, 8, 16, 64)) -> np.ndarray:
    n = sum(_smooth_noise(rng, size, c) / (i + 1) for i, c in enumerate(octaves))
    n -= n.min()
    return n / max(n.max(), 1e-6)


def _tint(gray: np.ndarray, c0, c1) -> np.ndarray:
    c0, c1 = np.asarray(c0, np.float32), np.asarray(c1, np.float32)
    return (c0 + gray[..., None] * (c1 - c0)).clip(0, 255).astype(np.uint8)


def wood_texture(rng, size: int = 512) -> np.ndarray:
    """(size, size, 3) uint8 wood grain."""
    palettes = [((150, 100, 60), (205, 160, 110)), ((80, 50, 30), (130, 85, 50)), ((190, 150, 100), (235, 205, 160)),
                ((120, 60, 40), (170, 100, 70)), ((100, 90, 80), (160, 150, 135))]
    c0, c1 = palettes[rng.integers(len(palettes))]
    y = np.linspace(0, 1, size, dtype=np.float32)[:, None]
    warp = _fractal(rng, size, (3, 6, 12)) * rng.uniform(2, 6)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (rng.uniform(8, 20) * y + warp))
    fine = _smooth_noise(rng, size, 256)
    return _tint(0.75 * rings ** 1.5 + 0.25 * fine, c0, c1)


def stone_texture(rng, size: int = 512) -> np.ndarray:
    """(size, size, 3) uint8 marble / granite."""
    base = rng.uniform(60, 220)
    c0 = np.clip(base - 60 + rng.normal(0, 10, 3), 0, 255)
    c1 = np.clip(base + 30 + rng.normal(0, 10, 3), 0, 255)
    f = _fractal(rng, size)
    veins = np.abs(np.sin(2 * np.pi * (3 * np.linspace(0, 1, size)[None, :] + 4 * f))) ** 0.3
    speckle = rng.random((size, size)).astype(np.float32)
    return _tint(0.5 * f + 0.35 * veins + 0.15 * speckle, c0, c1)


def cloth_texture(rng, size: int = 512) -> np.ndarray:
    """(size, size, 3) uint8 woven tablecloth, plain or checked."""
    c = rng.uniform(40, 230, 3)
    yy, xx = np.mgrid[0:size, 0:size]
    weave = 0.85 + 0.15 * (((xx // 2) + (yy // 2)) % 2)
    img = c[None, None, :] * weave[..., None]
    if rng.random() < 0.6:  # checked pattern
        period = int(rng.integers(24, 96))
        check = ((xx // period + yy // period) % 2).astype(bool)
        img[check] = img[check] * 0.4 + 255 * 0.6 * (rng.random() < 0.5)
    img *= (0.9 + 0.1 * _smooth_noise(rng, size, 32))[..., None]
    return img.clip(0, 255).astype(np.uint8)


def paint_texture(rng, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 painted wall with faint blotches."""
    c = rng.uniform(90, 245, 3) if rng.random() < 0.7 else rng.uniform(30, 200, 3)
    return (c[None, None, :] * (0.92 + 0.08 * _fractal(rng, size, (4, 16)))[..., None]).clip(0, 255).astype(np.uint8)


TABLE_TEXTURES = {"wood": wood_texture, "stone": stone_texture, "cloth": cloth_texture}


def _quad(corners: np.ndarray, texture: np.ndarray, tile_mm: float) -> trimesh.Trimesh:
    """Textured rectangle from 4 corners (counter-clockwise seen from the front), UVs repeating every tile_mm."""
    a, b, _, d = corners
    u_len, v_len = np.linalg.norm(b - a), np.linalg.norm(d - a)
    uv = np.array([[0, 0], [u_len, 0], [u_len, v_len], [0, v_len]]) / tile_mm
    mat = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(texture), diffuse=[255, 255, 255, 255])
    return trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], visual=trimesh.visual.TextureVisuals(uv=uv, material=mat),
                           process=False)


def build_backdrop(rng: np.random.Generator, cfg: SynthConfig) -> tuple[list[trimesh.Trimesh], str]:
    """Walls and floor of a box around the origin, each with its own random texture (the random
    backgrounds of ShapeNet6D-style images), 2.2 to 3 times the largest camera distance away; open at the
    top, where the key light is."""
    h = rng.uniform(2.2, 3.0) * cfg.cam_distance_mm[1]
    makers = [wood_texture, stone_texture, cloth_texture, paint_texture]
    c = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    faces = [np.c_[c, np.full(4, -h)]]  # the floor, facing up
    for i in range(4):  # walls face the centre
        p, q = c[i], c[(i + 1) % 4]
        faces.append(np.array([[*q, -h], [*p, -h], [*p, h], [*q, h]]))
    meshes = [_quad(f, makers[rng.integers(len(makers))](rng, 256), rng.uniform(200, 1200)) for f in faces]
    return meshes, "backdrop"


def build_room(rng: np.random.Generator, cfg: SynthConfig) -> tuple[list[trimesh.Trimesh], str]:
    """Table (textured top + plain sides), floor and four walls, in world coordinates (mm)."""
    kind = list(TABLE_TEXTURES)[rng.integers(len(TABLE_TEXTURES))]
    tex = TABLE_TEXTURES[kind](rng, cfg.texture_px)
    tw, td = (s / 2 for s in cfg.table_size_mm)
    tile = rng.uniform(300, 700)
    meshes = [_quad(np.array([[-tw, -td, 0], [tw, -td, 0], [tw, td, 0], [-tw, td, 0]], float), tex, tile)]
    side = trimesh.creation.box((2 * tw, 2 * td, 40.0), transform=make_T(np.eye(3), [0, 0, -20.5]))
    side.visual.vertex_colors = np.r_[tex.reshape(-1, 3).mean(0) * 0.8, 255].astype(np.uint8)
    meshes.append(side)
    h, floor_z, top = cfg.room_half_mm, -750.0, 1800.0
    wall = paint_texture(rng)
    floor = wood_texture(rng, 256) if rng.random() < 0.5 else stone_texture(rng, 256)
    meshes.append(_quad(np.array([[-h, -h, floor_z], [h, -h, floor_z], [h, h, floor_z], [-h, h, floor_z]]), floor, 800))
    corners = [np.array([-h, -h]), np.array([h, -h]), np.array([h, h]), np.array([-h, h])]
    for i in range(4):  # walls face the room centre
        p, q = corners[i], corners[(i + 1) % 4]
        meshes.append(_quad(np.array([[*q, floor_z], [*p, floor_z], [*p, top], [*q, top]]), wall, 1000))
    return meshes, kind


# ---------------------------------------------------------------- layout
def _footprint(size_xy: np.ndarray, yaw: float, centre: np.ndarray) -> np.ndarray:
    """(4, 2) corners of an object's rotated bounding rectangle on the table."""
    hx, hy = size_xy / 2
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    return centre + np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ R.T


def rectangles_overlap(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Separating-axis test of two convex (4, 2) rectangles, grown by `gap`."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            n = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ n, b @ n
            if pa.max() + gap < pb.min() or pb.max() + gap < pa.min():
                return False
    return True


def place_objects(rng: np.random.Generator, sizes: list[np.ndarray], cfg: SynthConfig, tries: int = 200
                  ) -> list[np.ndarray]:
    """Upright poses T_m2w of objects (models centred at their box centre) on the table, no two footprints
    overlapping; objects that do not fit after `tries` are dropped (their entry is None)."""
    placed, out = [], []
    for size in sizes:
        pose = None
        for _ in range(tries):
            r = cfg.layout_radius_mm * np.sqrt(rng.random())
            phi = rng.uniform(0, 2 * np.pi)
            centre, yaw = r * np.array([np.cos(phi), np.sin(phi)]), rng.uniform(0, 2 * np.pi)
            fp = _footprint(size[:2], yaw, centre)
            if not any(rectangles_overlap(fp, other, cfg.min_gap_mm) for other in placed):
                placed.append(fp)
                pose = make_T(axis_angle_to_R([0, 0, 1], yaw), [centre[0], centre[1], size[2] / 2])
                break
        out.append(pose)
    return out


def float_objects(rng: np.random.Generator, diameters: list[float], cfg: SynthConfig, tries: int = 200
                  ) -> list[np.ndarray | None]:
    """Poses T_m2w of objects in any orientation around the origin, within cfg.layout_radius_mm, their
    bounding spheres apart by cfg.min_gap_mm; objects that do not fit after `tries` get None."""
    from scipy.spatial.transform import Rotation

    placed: list[tuple[np.ndarray, float]] = []
    out = []
    for d in diameters:
        pose = None
        for _ in range(tries):
            centre = cfg.layout_radius_mm * rng.uniform(-1, 1, 3) * np.array([1.0, 1.0, 0.5])
            if all(np.linalg.norm(centre - c) > (d + e) / 2 + cfg.min_gap_mm for c, e in placed):
                placed.append((centre, d))
                pose = make_T(Rotation.random(random_state=rng).as_matrix(), centre)
                break
        out.append(pose)
    return out


# ---------------------------------------------------------------- lights and cameras
def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """Approximate (3,) RGB in 0..1 of a black body at `kelvin` (fit valid for 1000..12000 K)."""
    t = kelvin / 100.0
    r = 1.0 if t <= 66 else np.clip(1.2929 * (t - 60) ** -0.1332, 0, 1)
    g = np.clip(0.3901 * np.log(t) - 0.6318, 0, 1) if t <= 66 else np.clip(1.1298 * (t - 60) ** -0.0755, 0, 1)
    b = 1.0 if t >= 66 else (0.0 if t <= 19 else np.clip(0.5432 * np.log(t - 10) - 1.1962, 0, 1))
    return np.array([r, g, b], dtype=np.float64)


@dataclass
class Lighting:
    """World-frame lighting of a scene: a shadow-casting key spot light, a directional fill, ambient."""

    key_pos: np.ndarray
    key_color: np.ndarray
    key_irradiance: float
    fill_dir: np.ndarray
    fill_color: np.ndarray
    fill_intensity: float
    ambient: np.ndarray
    style: str

    def in_camera(self, T_w2c: np.ndarray, shadows: bool) -> list[Light]:
        R, key_c = T_w2c[:3, :3], T_w2c[:3, :3] @ self.key_pos + T_w2c[:3, 3]
        dist = np.linalg.norm(self.key_pos)
        key_dir = R @ (-self.key_pos / dist)
        return [Light("spot", key_dir, key_c, self.key_color, self.key_irradiance * dist ** 2, shadows, 45.0),
                Light("directional", R @ self.fill_dir, np.zeros(3), self.fill_color, self.fill_intensity)]


def sample_lighting(rng: np.random.Generator) -> Lighting:
    """Lights whose direction, intensity and colour temperature vary; some scenes dim, some harsh."""
    style = rng.choice(["normal", "normal", "dim", "harsh", "warm"])
    el, az = np.radians(rng.uniform(35, 85)), rng.uniform(0, 2 * np.pi)
    key_pos = rng.uniform(1200, 2000) * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    kelvin = {"warm": rng.uniform(2500, 3500)}.get(style, rng.uniform(3500, 7500))
    key, fill, amb = {"normal": (rng.uniform(3, 6), rng.uniform(0.5, 1.5), rng.uniform(0.25, 0.45)),
                      "dim": (rng.uniform(0.8, 1.8), rng.uniform(0.1, 0.4), rng.uniform(0.08, 0.18)),
                      "harsh": (rng.uniform(8, 14), rng.uniform(0.0, 0.3), rng.uniform(0.05, 0.15)),
                      "warm": (rng.uniform(3, 6), rng.uniform(0.4, 1.0), rng.uniform(0.2, 0.4))}[style]
    fill_dir = -np.array([np.cos(az + np.pi), np.sin(az + np.pi), rng.uniform(0.3, 1.5)])
    color = kelvin_to_rgb(kelvin)
    return Lighting(key_pos, color, key, fill_dir / np.linalg.norm(fill_dir), kelvin_to_rgb(rng.uniform(4000, 8000)),
                    fill, amb * color, str(style))


def sample_camera(rng: np.random.Generator, target: np.ndarray, cfg: SynthConfig, azimuth: float,
                  min_distance_mm: float = 0.0) -> np.ndarray:
    """T_w2c of a camera cfg.cam_distance_mm (at least `min_distance_mm`) from `target` at
    cfg.cam_elevation_deg, with a little roll."""
    lo, hi = cfg.cam_distance_mm
    d = rng.uniform(min(max(lo, min_distance_mm), hi), hi)
    el = np.radians(rng.uniform(*cfg.cam_elevation_deg))
    eye = target + d * np.array([np.cos(el) * np.cos(azimuth), np.cos(el) * np.sin(azimuth), np.sin(el)])
    T_c2w = look_at(eye, target)
    roll = axis_angle_to_R([0, 0, 1], np.radians(rng.uniform(-cfg.cam_roll_deg, cfg.cam_roll_deg)))
    T_c2w[:3, :3] = T_c2w[:3, :3] @ roll
    return invert_T(T_c2w)


def add_depth_noise(rng: np.random.Generator, depth: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """Sensor-like depth: z^2-growing Gaussian noise, holes at random and along depth edges."""
    d = depth.copy()
    valid = d > 0
    d[valid] += rng.normal(0, 1, valid.sum()) * cfg.depth_noise_std_mm * (d[valid] / 1000.0) ** 2
    edges = cv2.Canny((depth / 4).clip(0, 255).astype(np.uint8), 10, 30) > 0
    holes = rng.random(d.shape) < cfg.depth_hole_fraction
    holes |= edges & (rng.random(d.shape) < 0.5)
    d[holes] = 0
    return d.astype(np.float32)


# ---------------------------------------------------------------- scenes
@dataclass
class SceneSpec:
    """Everything random about a scene, drawn from its seed."""

    obj_ids: list[int]
    T_m2w: list[np.ndarray]
    room: list[trimesh.Trimesh]
    table: str
    lighting: Lighting
    K: np.ndarray
    T_w2c: list[np.ndarray]


def sample_scene(rng: np.random.Generator, obj_ids: list[int], models_info: dict[int, dict], cfg: SynthConfig,
                 floating: bool = False) -> SceneSpec:
    """A tabletop scene of `obj_ids`, or with `floating` the objects in any orientation inside a box of
    random textures (ShapeNet6D-like: objects over random backgrounds)."""
    sizes = [np.array([models_info[i]["size_x"], models_info[i]["size_y"], models_info[i]["size_z"]]) for i in obj_ids]
    order = np.argsort([-np.prod(s[:2]) for s in sizes])  # big footprints first: fewer rejections
    if floating:
        placed = float_objects(rng, [float(np.linalg.norm(sizes[i])) for i in order], cfg)
    else:
        placed = place_objects(rng, [sizes[i] for i in order], cfg)
    poses = dict(zip(order, placed))
    kept = [i for i in range(len(obj_ids)) if poses[i] is not None]
    ids, T_m2w = [obj_ids[i] for i in kept], [poses[i] for i in kept]
    room, table = build_backdrop(rng, cfg) if floating else build_room(rng, cfg)
    lighting = sample_lighting(rng)
    f = rng.uniform(*cfg.focal_px) * cfg.width / 640.0
    K = make_K(f, f, (cfg.width - 1) / 2 + rng.normal(0, 2), (cfg.height - 1) / 2 + rng.normal(0, 2))
    centre = np.mean([T[:3, 3] for T in T_m2w], axis=0) * np.array([1, 1, 1 if floating else 0])
    az0 = rng.uniform(0, 2 * np.pi)
    tan_half_fov = (min(cfg.width, cfg.height) / 2) / f
    cams = []
    for v in range(cfg.views_per_scene):  # azimuths stratified around the table
        # half of the views frame the whole layout, the others one object, kept whole in the image
        if v % 2 == 0:
            target, radius = centre + np.r_[rng.normal(0, 40, 2), rng.uniform(0, 60)], cfg.layout_radius_mm * 0.6
        else:
            k = rng.integers(len(ids))
            target, radius = T_m2w[k][:3, 3].copy(), models_info[ids[k]]["diameter"] / 2
        az = az0 + 2 * np.pi * (v + rng.uniform(-0.3, 0.3)) / cfg.views_per_scene
        cams.append(sample_camera(rng, target, cfg, az, min_distance_mm=1.2 * radius / tan_half_fov))
    return SceneSpec(ids, T_m2w, room, table, lighting, K, cams)


def render_scene(spec: SceneSpec, models: dict[int, object], depth_models: dict[int, object], cfg: SynthConfig,
                 rng: np.random.Generator, renderer: Renderer) -> list[SceneView]:
    """Render every view of a scene with BOP-style masks.

    Args:
        models: obj_id -> textured mesh for RGB. depth_models: obj_id -> BOP mesh (the PLY) for masks.
    """
    views = []
    for T_w2c in spec.T_w2c:
        objects = [(m, T_w2c) for m in spec.room] + [(models[i], T_w2c @ T) for i, T in zip(spec.obj_ids, spec.T_m2w)]
        rgb, depth = renderer.render(objects, spec.K, cfg.width, cfg.height,
                                     lights=spec.lighting.in_camera(T_w2c, cfg.shadows),
                                     ambient=spec.lighting.ambient, shadows=cfg.shadows)
        gts = [{"obj_id": int(i), "T_m2c": T_w2c @ T} for i, T in zip(spec.obj_ids, spec.T_m2w)]
        obj_depths = [renderer.render_depth(depth_models[g["obj_id"]], g["T_m2c"], spec.K, cfg.width, cfg.height)
                      for g in gts]
        masks, visib = object_masks(obj_depths, depth, cfg.mask_tol_mm)
        if cfg.depth_noise:
            depth = add_depth_noise(rng, depth, cfg)
        views.append(SceneView(rgb, depth, spec.K, T_w2c, gts, masks, visib))
    return views


def add_same_category(ids: list[int], pool: list[int], categories: dict[int, str], rng: np.random.Generator,
                      count: int = 2) -> list[int]:
    """`ids` plus, for up to `count` of its objects, another object of the same category from `pool`
    (one not in the scene yet): distractors that only the prompt's colour and shape words tell apart."""
    out = list(ids)
    for i in rng.permutation(ids).tolist():
        if count == 0:
            break
        siblings = [j for j in pool if categories.get(j) == categories.get(i) and j not in out]
        if categories.get(i) and siblings:
            out.append(int(siblings[rng.integers(len(siblings))]))
            count -= 1
    return out


def scene_object_ids(obj_ids: list[int], scene_id: int, seed: int, cfg: SynthConfig) -> list[int]:
    """Objects of scene `scene_id`: consecutive chunks of a stream of seeded permutations of `obj_ids`,
    so every object appears about equally often; depends only on (obj_ids, scene_id, seed)."""
    rng = np.random.default_rng([seed, 7919])
    lo, hi = cfg.objects_per_scene
    ks = rng.integers(lo, hi + 1, scene_id + 1)
    start, end = int(ks[:scene_id].sum()), int(ks[: scene_id + 1].sum())
    n = len(obj_ids)
    stream = []
    for rep in range(end // n + 1):
        stream.extend(np.random.default_rng([seed, 104729, rep]).permutation(sorted(obj_ids)).tolist())
    chunk = stream[start:end]
    return list(dict.fromkeys(chunk))  # an object once per scene
