"""Offscreen RGB-D rendering with pyrender on OSMesa (CPU), in BOP conventions.

Everything is given in the OpenCV camera frame (mm): each mesh comes with its `T_m2c`, lights with
directions / positions in camera coordinates. Depth comes back in mm, 0 = background.
pyrender samples pixel centres at +0.5 while OpenCV / BOP put them at integers, so the principal point
is shifted by half a pixel when the camera is built (checked by tests/test_rendering.py).
"""
from __future__ import annotations

import importlib.util
import os
import weakref
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from oryon.errors import OryonInputError
from oryon.geometry import check_K

if TYPE_CHECKING:
    import pyrender


@contextmanager
def opengl_platform():
    """PYOPENGL_PLATFORM = osmesa (or the caller's own choice, e.g. ``egl``) while PyOpenGL and pyrender
    read it (at import and when a context is made), restored afterwards: the host process keeps its
    environment."""
    before = os.environ.get("PYOPENGL_PLATFORM")
    os.environ["PYOPENGL_PLATFORM"] = before or "osmesa"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("PYOPENGL_PLATFORM", None)


@lru_cache(maxsize=1)
def _gl() -> SimpleNamespace:
    """pyrender, imported on first use, and our two adaptations of it."""
    if importlib.util.find_spec("pyrender") is None:
        raise OryonInputError("rendering needs pyrender: pip install 'oryon[synth]' and then "
                              "pip install --no-deps pyrender==0.1.45 (see scripts/setup.sh)")
    # torchvision (through triton) segfaults when first imported after an OSMesa context exists.
    if importlib.util.find_spec("torchvision") is not None:
        import torchvision.ops  # noqa: F401
    with opengl_platform():
        import pyrender
        from pyrender.shader_program import ShaderProgramCache

    class ProgramCache(ShaderProgramCache):
        """pyrender keys compiled shaders by the current GL context object; OSMesa hands out a new,
        unequal pointer object on every query, so every draw call recompiled its shaders (~1 ms each).
        One cache per renderer (= per context) needs no context in the key."""

        def __init__(self):
            super().__init__()
            self._by_key = {}

        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted((defines or {}).items())))
            if key not in self._by_key:
                self._by_key[key] = super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            return self._by_key[key]

        def clear(self):
            super().clear()
            self._by_key = {}

    class Mesh(pyrender.Mesh):
        """pyrender.Mesh whose bounds do not use ``np.infty`` (gone in numpy 2), so numpy stays unpatched."""

        @property
        def bounds(self) -> np.ndarray:
            b = np.array([p.bounds for p in self.primitives])  # (P, 2, 3)
            return np.stack([b[:, 0].min(0), b[:, 1].max(0)])

    return SimpleNamespace(pyrender=pyrender, ProgramCache=ProgramCache, Mesh=Mesh)


# OpenCV camera (y down, +Z forward) -> OpenGL camera (y up, -Z forward)
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
ZNEAR_MM, ZFAR_MM = 10.0, 20000.0


@dataclass
class Light:
    """A light in camera coordinates.

    kind: "directional" (`direction` = where the light travels) or "point" / "spot" (at `position`, mm,
    shining along `direction`). `color` is linear RGB in 0..1; `intensity` in pyrender units (point and
    spot lights fall off with squared distance in mm, so they need intensities ~1e6).
    """

    kind: str = "directional"
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    intensity: float = 3.0
    shadows: bool = False
    cone_deg: float = 40.0

    def pose(self) -> np.ndarray:
        """(4, 4) pose of the pyrender light node: pyrender lights shine along their local -Z."""
        z = -np.asarray(self.direction, dtype=np.float64)
        z /= np.linalg.norm(z)
        helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        T[:3, 3] = self.position
        return T

    def to_pyrender(self):
        color, i = np.asarray(self.color, dtype=np.float64), float(self.intensity)
        pyrender = _gl().pyrender
        if self.kind == "directional":
            return pyrender.DirectionalLight(color=color, intensity=i)
        if self.kind == "point":
            return pyrender.PointLight(color=color, intensity=i)
        if self.kind == "spot":
            cone = np.radians(self.cone_deg)
            return pyrender.SpotLight(color=color, intensity=i, innerConeAngle=0.6 * cone, outerConeAngle=cone)
        raise OryonInputError(f"unknown light kind {self.kind!r}")


def intrinsics_camera(K: np.ndarray) -> pyrender.IntrinsicsCamera:
    """pyrender camera for OpenCV intrinsics (pixel centres at integers)."""
    K = check_K(K)
    return _gl().pyrender.IntrinsicsCamera(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5,
                                     znear=ZNEAR_MM, zfar=ZFAR_MM)


def _check_size(width: int, height: int) -> tuple[int, int]:
    if int(width) <= 0 or int(height) <= 0:
        raise OryonInputError(f"image size must be positive, got {width}x{height}")
    return int(width), int(height)


def to_render_mesh(mesh) -> pyrender.Mesh:
    """trimesh.Trimesh / trimesh.Scene (textured, vertex-coloured or plain) -> pyrender.Mesh."""
    gl = _gl()
    if isinstance(mesh, gl.pyrender.Mesh):
        return mesh
    if isinstance(mesh, trimesh.Scene):
        parts = mesh.dump(concatenate=False)
        return gl.Mesh(primitives=[p for part in parts for p in gl.pyrender.Mesh.from_trimesh(part, smooth=False).primitives])
    if isinstance(mesh, trimesh.Trimesh):
        return gl.Mesh(primitives=gl.pyrender.Mesh.from_trimesh(mesh, smooth=False).primitives)
    raise OryonInputError(f"cannot render a {type(mesh).__name__}")


def _depth_mesh(mesh) -> pyrender.Mesh:
    """Geometry-only pyrender mesh (no textures to upload) for depth renders."""
    if isinstance(mesh, trimesh.Scene):
        mesh = mesh.dump(concatenate=True)
    if not isinstance(mesh, trimesh.Trimesh):
        raise OryonInputError(f"cannot render the depth of a {type(mesh).__name__}")
    gl = _gl()
    plain = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    return gl.Mesh(primitives=gl.pyrender.Mesh.from_trimesh(plain, smooth=False).primitives)


class Renderer:
    """One reusable offscreen GL context (created on first use, resized as needed).

    Meshes converted for rendering are cached per source object (weakly), so rendering the same
    trimesh many times converts it once. Depth-only renders use a second context: pyrender frees the GPU
    buffers of meshes missing from the scene it draws, so sharing one context would re-upload every
    texture of a scene after each mask render.
    """

    def __init__(self):
        self._r: pyrender.OffscreenRenderer | None = None
        self._rd: pyrender.OffscreenRenderer | None = None
        self._meshes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self._depth_meshes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def _renderer(self, width: int, height: int, depth_only: bool = False) -> pyrender.OffscreenRenderer:
        attr = "_rd" if depth_only else "_r"
        r = getattr(self, attr)
        if r is None:
            gl = _gl()
            r = gl.pyrender.OffscreenRenderer(width, height)
            r._renderer._program_cache = gl.ProgramCache()
            setattr(self, attr, r)
        r.viewport_width, r.viewport_height = width, height
        return r

    def _cached(self, cache: weakref.WeakKeyDictionary, mesh, convert) -> pyrender.Mesh:
        if isinstance(mesh, _gl().pyrender.Mesh):
            return mesh
        try:
            if mesh not in cache:
                cache[mesh] = convert(mesh)
            return cache[mesh]
        except TypeError:  # not weak-referenceable / hashable: convert every time
            return convert(mesh)

    def render(self, objects, K: np.ndarray, width: int, height: int, lights=(),
               ambient: float | np.ndarray = 0.3, bg_color=(0.0, 0.0, 0.0),
               shadows: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Render a scene.

        Args:
            objects: iterable of (mesh, T_m2c (4, 4) mm); mesh a trimesh.Trimesh / Scene or pyrender.Mesh.
            K: (3, 3) OpenCV intrinsics. width, height: image size.
            lights: iterable of `Light`. ambient: scalar or RGB ambient light.
            shadows: cast shadows from directional and spot lights that have `shadows` set.
        Returns:
            rgb (H, W, 3) uint8, depth (H, W) float32 mm (0 = background).
        """
        width, height = _check_size(width, height)
        amb = np.broadcast_to(np.asarray(ambient, dtype=np.float64), (3,))
        pyrender = _gl().pyrender
        scene = pyrender.Scene(bg_color=np.r_[np.asarray(bg_color, dtype=np.float64), 1.0], ambient_light=amb)
        for mesh, T in objects:
            scene.add(self._cached(self._meshes, mesh, to_render_mesh), pose=np.asarray(T, dtype=np.float64))
        for light in lights:
            scene.add(light.to_pyrender(), pose=light.pose())
        scene.add(intrinsics_camera(K), pose=_CV_TO_GL)
        flags = pyrender.RenderFlags.NONE
        if shadows:  # pyrender's flags switch shadows per light kind, not per light
            kinds = {light.kind for light in lights if light.shadows}
            if "directional" in kinds:
                flags |= pyrender.RenderFlags.SHADOWS_DIRECTIONAL
            if "spot" in kinds:
                flags |= pyrender.RenderFlags.SHADOWS_SPOT
        with opengl_platform():  # pyrender makes a new context when the size changes
            rgb, depth = self._renderer(width, height).render(scene, flags=flags)
        return np.ascontiguousarray(rgb[:, :, :3]), depth.astype(np.float32)

    def render_depth(self, mesh, T_m2c: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
        """(H, W) float32 depth in mm of one mesh at pose T_m2c, 0 = background."""
        width, height = _check_size(width, height)
        pyrender = _gl().pyrender
        scene = pyrender.Scene()
        scene.add(self._cached(self._depth_meshes, mesh, _depth_mesh), pose=np.asarray(T_m2c, dtype=np.float64))
        scene.add(intrinsics_camera(K), pose=_CV_TO_GL)
        with opengl_platform():
            depth = self._renderer(width, height, depth_only=True).render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
        return depth.astype(np.float32)

    def close(self) -> None:
        for attr in ("_r", "_rd"):
            r = getattr(self, attr)
            if r is not None:
                with opengl_platform():
                    r.delete()
                setattr(self, attr, None)


_DEFAULT: Renderer | None = None


def default_renderer() -> Renderer:
    """The process-wide renderer (one GL context per process)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Renderer()
    return _DEFAULT


def render_depth(mesh, T_m2c: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) float32 depth in mm of `mesh` (mm) at pose `T_m2c`, 0 = background."""
    return default_renderer().render_depth(mesh, T_m2c, K, width, height)


def object_masks(depths: list[np.ndarray], scene_depth: np.ndarray, tol_mm: float = 1.0
                 ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """BOP-style masks from per-object depth renders.

    Args:
        depths: per object (H, W) depth rendered alone. scene_depth: (H, W) depth of the full scene.
    Returns:
        masks (object silhouette) and visible masks (silhouette where the object is the front surface).
    """
    masks = [d > 0 for d in depths]
    visib = [m & (np.abs(d - scene_depth) < tol_mm) for m, d in zip(masks, depths)]
    return masks, visib
