"""What one request of the browser demo does, without any HTTP: uploaded files -> views -> pose -> pictures.

A request is a JSON object (see `EstimateRequest.from_json`); uploaded files arrive base64-encoded and are
written to a temporary folder so that they are read by exactly the loaders `oryon estimate` uses
(`oryon.data.view.load_view`). A slot left empty takes the bundled example's file, so the page opens on
the example pair. Networks are loaded once per model setting and kept (`ModelCache`); every other setting
(mask threshold, solver, any ``section.key=value`` override) only builds a new, cheap `PipelineConfig`.
"""
from __future__ import annotations

import base64
import binascii
import re
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from oryon.config import PROFILES, PipelineConfig, apply_overrides, profile_overrides
from oryon.data.view import View, load_view
from oryon.demo import example_dir
from oryon.errors import OryonInputError
from oryon.geometry import backproject, transform_points
from oryon.io import read_json

SIDES = ("anchor", "query")
FILE_KINDS = ("rgb", "depth", "intrinsics")
EXAMPLE_FILES = {"rgb": "{side}_rgb.png", "depth": "{side}_depth.png", "intrinsics": "{side}_camera.json"}
# PipelineConfig fields that pick the network weights: a change reloads the model, anything else does not
MODEL_FIELDS = ("model", "checkpoint", "clip_weights", "swin_weights", "catseg_weights", "device")
MAX_OBJECT_POINTS = 6000   # per object cloud sent to the 3D view
SCENE_STRIDE = 4           # every 4th pixel of the query depth in each direction for the scene cloud
JPEG_QUALITY = 88


@dataclass
class Upload:
    """A file sent by the browser: its name (for messages) and its bytes."""

    name: str
    data: bytes


@dataclass
class EstimateRequest:
    """One run of the demo. files[side][kind] is an Upload or None (= the bundled example's file)."""

    prompt: str
    model: str = "lite"
    profile: str | None = None
    mask_threshold: float | None = None
    solver: str | None = None
    overrides: list[str] = field(default_factory=list)
    depth_scales: dict = field(default_factory=dict)   # side -> float or None
    files: dict = field(default_factory=dict)          # side -> kind -> Upload | None

    @classmethod
    def from_json(cls, obj) -> "EstimateRequest":
        """Parse the page's JSON: {prompt, model, profile, mask_threshold, solver, overrides: "k=v lines",
        anchor|query: {rgb|depth|intrinsics: {name, data: base64} | null, depth_scale: number | ""}}."""
        if not isinstance(obj, dict):
            raise OryonInputError("the request must be a JSON object")
        prompt = str(obj.get("prompt") or "").strip()
        if not prompt:
            raise OryonInputError("the prompt is empty: name the object, e.g. 'red and white mug'")
        model = str(obj.get("model") or "lite").strip()
        files, scales = {}, {}
        for side in SIDES:
            part = obj.get(side) or {}
            if not isinstance(part, dict):
                raise OryonInputError(f"{side}: expected an object with rgb, depth, intrinsics, depth_scale")
            files[side] = {kind: _upload(part.get(kind), f"{side} {kind}") for kind in FILE_KINDS}
            scales[side] = _optional_float(part.get("depth_scale"), f"{side} depth scale")
        return cls(prompt=prompt, model=model, profile=str(obj["profile"]).strip() if obj.get("profile") else None,
                   mask_threshold=_optional_float(obj.get("mask_threshold"), "mask threshold"),
                   solver=str(obj["solver"]).strip() if obj.get("solver") else None,
                   overrides=parse_override_lines(obj.get("overrides") or ""),
                   depth_scales=scales, files=files)

    def config(self) -> PipelineConfig:
        """PipelineConfig of this request: defaults, then its profile's, the form's settings, the free overrides."""
        cfg = PipelineConfig()
        cfg.model = self.model
        form = []
        if self.mask_threshold is not None:
            form.append(f"mask_threshold={self.mask_threshold}")
        if self.solver:
            form.append(f"registration.solver={self.solver}")
        return apply_overrides(cfg, profile_overrides(self.profile) + form + self.overrides)


def _upload(value, what: str) -> Upload | None:
    if value in (None, "", {}):
        return None
    if not isinstance(value, dict) or "data" not in value:
        raise OryonInputError(f"{what}: expected a file")
    try:
        data = base64.b64decode(str(value["data"]), validate=True)
    except (binascii.Error, ValueError):
        raise OryonInputError(f"{what}: the upload is not valid base64") from None
    name = str(value.get("name") or what.replace(" ", "_"))
    if not data:
        raise OryonInputError(f"{what}: the file {name!r} is empty")
    return Upload(name, data)


def _optional_float(value, what: str) -> float | None:
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise OryonInputError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(out):
        raise OryonInputError(f"{what} must be finite, got {value!r}")
    return out


def parse_override_lines(text: str) -> list[str]:
    """'key=value' per line (blank lines and '# comments' skipped) -> the list `apply_overrides` takes."""
    lines = [ln.split("#", 1)[0].strip() for ln in str(text).splitlines()]
    return [ln for ln in lines if ln]


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", Path(name).name)[:80] or "file"


def load_request_views(req: EstimateRequest) -> tuple[View, View]:
    """Both views of a request, through `load_view` (uploads are written to a temp folder first).
    Messages name the user's file (not our temp path) and the view."""
    example = example_dir()
    with tempfile.TemporaryDirectory(prefix="oryon-app-") as tmp:
        views = []
        for side in SIDES:
            paths = {}
            for kind in FILE_KINDS:
                up = req.files.get(side, {}).get(kind)
                if up is None:
                    paths[kind] = example / EXAMPLE_FILES[kind].format(side=side)
                else:
                    (Path(tmp) / f"{side}-{kind}").mkdir()
                    paths[kind] = Path(tmp) / f"{side}-{kind}" / _safe_name(up.name)
                    paths[kind].write_bytes(up.data)
            try:
                views.append(load_view(paths["rgb"], paths["depth"], paths["intrinsics"],
                                       req.depth_scales.get(side), name=side))
            except OryonInputError as e:
                message = re.sub(re.escape(tmp) + r"/[a-z]+-[a-z]+/", "", str(e)).replace(f"{example}/", "example ")
                raise OryonInputError(message if message.startswith(f"{side}:") else f"{side}: {message}") from None
        return views[0], views[1]


class ModelCache:
    """Networks loaded once per weight setting (`MODEL_FIELDS`); the newest `size` are kept."""

    def __init__(self, size: int = 2):
        self.size = size
        self._models: dict[tuple, object] = {}
        self.loads = 0
        self._lock = threading.Lock()

    def get(self, cfg: PipelineConfig):
        from oryon.pipeline import load_model

        key = tuple(getattr(cfg, f) for f in MODEL_FIELDS)
        with self._lock:
            if key not in self._models:
                while len(self._models) >= self.size:
                    self._models.pop(next(iter(self._models)))
                self._models[key] = load_model(cfg)
                self.loads += 1
            return self._models[key]


def _data_uri(rgb: np.ndarray) -> str:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _b64(array: np.ndarray, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _spread(n: int, k: int) -> np.ndarray:
    """At most k evenly spread indices of range(n)."""
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).astype(np.int64)


def scene_clouds(anchor: View, query: View, result) -> dict:
    """Point clouds for the 3D view, all in the query camera frame (mm), base64 little-endian:
    'object_a' (the anchor's masked points moved by T_aq), 'object_q' (the query's masked points) and
    'scene' (every SCENE_STRIDE-th query pixel with depth) with 'scene_rgb' (uint8 colours)."""
    out = {}
    pts_a = backproject(anchor.depth, anchor.K, result.mask_a)[0]
    pts_q = backproject(query.depth, query.K, result.mask_q)[0]
    pts_a = pts_a[_spread(len(pts_a), MAX_OBJECT_POINTS)]
    pts_q = pts_q[_spread(len(pts_q), MAX_OBJECT_POINTS)]
    if result.ok:
        out["object_a"] = _b64(transform_points(result.T_aq, pts_a), "<f4")
    out["object_q"] = _b64(pts_q, "<f4")
    grid = np.zeros(query.size, bool)
    grid[::SCENE_STRIDE, ::SCENE_STRIDE] = True
    scene, uv = backproject(query.depth, query.K, grid)
    uv = np.asarray(uv).astype(np.int64)
    out["scene"] = _b64(scene, "<f4")
    out["scene_rgb"] = _b64(query.rgb[uv[:, 1], uv[:, 0]], "u1")
    return out


def format_pose(T: np.ndarray) -> list[list[str]]:
    """The 4x4 pose as the page prints it (3 decimals)."""
    return [[f"{v:.3f}" for v in row] for row in np.asarray(T)]


class DemoService:
    """The demo's state: the model cache and one lock, so requests run one at a time on the CPU."""

    def __init__(self, cache: ModelCache | None = None):
        self.cache = cache or ModelCache()
        self._run_lock = threading.Lock()

    def example_defaults(self) -> dict:
        info = read_json(example_dir() / "example.json")
        # the form's fields under each profile, for the page to show when one is chosen
        profiles = {name: apply_overrides(PipelineConfig(), profile_overrides(name)) for name in PROFILES}
        cfg = profiles["default"]
        return {"prompt": info["prompt"], "object": info.get("object"), "model": cfg.model, "profile": "default",
                "mask_threshold": cfg.mask_threshold, "solver": cfg.registration.solver,
                "profiles": {name: {"mask_threshold": c.mask_threshold, "solver": c.registration.solver}
                             for name, c in profiles.items()}}

    def estimate(self, payload) -> dict:
        """Run one request; bad input raises OryonInputError (the server turns it into a message)."""
        from oryon import visualization as viz
        from oryon.pipeline import OryonPipeline

        t_start = time.perf_counter()
        req = EstimateRequest.from_json(payload)
        cfg = req.config()
        anchor, query = load_request_views(req)
        with self._run_lock:
            pipe = OryonPipeline(self.cache.get(cfg), cfg)
            result = pipe(anchor, query, req.prompt)
        pose_json = result.to_json() | {"prompt": req.prompt}
        masks = np.concatenate([viz.overlay_mask(anchor.rgb, result.mask_a, viz.MASK_A_COLOR),
                                viz.overlay_mask(query.rgb, result.mask_q, viz.MASK_Q_COLOR)], axis=1)
        matches = viz.draw_matches(anchor.rgb, query.rgb, result.matches.uv_a, result.matches.uv_q, result.inliers,
                                   mask_a=result.mask_a, mask_q=result.mask_q)
        out = {
            "ok": result.ok,
            "summary": result.summary(),
            "reason": result.reason,
            "pose": None if not result.ok else format_pose(result.T_aq),
            "confidence": float(result.confidence),
            "n_matches": int(len(result.matches)),
            "n_inliers": int(np.sum(result.inliers)),
            "timings": {k: round(v, 3) for k, v in result.timings.items()},
            "pose_json": pose_json,
            "images": {"masks": _data_uri(masks), "matches": _data_uri(matches)},
            "clouds": scene_clouds(anchor, query, result),
            "settings": "; ".join([cfg.model, *([f"profile {req.profile}"] if req.profile else []), *req.overrides]),
        }
        if result.ok:
            points_a = backproject(anchor.depth, anchor.K, result.mask_a)[0]
            out["images"]["pose"] = _data_uri(viz.pose_panel(
                anchor.rgb, query.rgb, result.mask_a, result.mask_q, result.matches.uv_a, result.matches.uv_q,
                result.inliers, points_a, result.T_aq, query.K, req.prompt, title_lines=[result.summary()]))
        out["seconds"] = round(time.perf_counter() - t_start, 3)
        return out
