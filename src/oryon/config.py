"""Typed configuration: each stage owns a dataclass whose defaults are the paper's values;
`PipelineConfig` gathers them and `apply_overrides` sets fields from CLI strings like
``registration.solver=ransac`` or ``matching.max_matches=300``. `PROFILES` names sets of such strings
(``--profile fast``)."""
from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field

from oryon.errors import OryonInputError
from oryon.mask_refine import MASK_REFINE_MODES, MaskRefineConfig
from oryon.matching import MatchingConfig
from oryon.registration import RegistrationConfig
from oryon.settings import check_setting, setting, torch_device_problem, validate_settings


@dataclass
class PipelineConfig:
    """End-to-end settings of `OryonPipeline`.

    model: preset name ("lite", "paper") or an Oryon checkpoint path (.safetensors).
    checkpoint: fusion + decoder weights for a preset (default: the shipped ones for "lite").
    clip_weights, swin_weights, catseg_weights: frozen weights of the "paper" preset (local files,
        or an open_clip tag / "torchvision" where the machine is online).
    encoder_dtype: "auto" | "bf16" | "fp32": precision of the frozen encoders (autocast); "auto", where
        the device runs bf16 natively, is bf16 for both paper encoders and for lite's text encoder
        (`oryon.model.oryon.resolve_encoder_dtype`), else fp32.
    mask_threshold: sigmoid probability above which a pixel is on the object.
    min_mask_pixels: fewer predicted object pixels (at feature resolution) means "object not found".
    min_inliers: a registration backed by fewer inlier matches is reported as a failure, not a pose.
    mask_refine: "joint" (default: snap the predicted masks to RGB-D segments, choosing the object in
        both views together, and checking the best pairs by their pose), "depth" (each view on its
        own, no pose check: `--profile fast`, about 0.7x the default's time per pair and 0.6x its AR on
        unseen objects) or "none" (the paper: the thresholded network mask); `oryon.mask_refine`,
        settings in `mask_refinement`, chosen on the seed-7 validation split (see README). Predicted
        masks only.
    depth_smoothing_mm: both depth maps go through a bilateral filter of this range sigma (mm) before
        mask refinement, matching and registration (`oryon.geometry.smooth_depth`; 0 = off): sensor noise
        is averaged within a surface, never across an object's outline or into a hole.
    """

    model: str = "lite"
    checkpoint: str | None = None
    clip_weights: str | None = None
    swin_weights: str | None = None
    catseg_weights: str | None = None
    device: str = setting("cpu", check=torch_device_problem)
    encoder_dtype: str = setting("auto", choices=("auto", "bf16", "fp32"))
    mask_threshold: float = setting(0.5, gt=0.0, lt=1.0)
    min_mask_pixels: int = setting(20, ge=1)
    min_inliers: int = setting(6, ge=3)  # a rigid transform needs 3 points
    mask_refine: str = setting("joint", choices=MASK_REFINE_MODES)
    mask_refinement: MaskRefineConfig = field(default_factory=MaskRefineConfig)
    depth_smoothing_mm: float = setting(8.0, ge=0.0)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)

    def __post_init__(self) -> None:
        validate_settings(self)


# Named ways to run the pipeline, as data: each is the overrides it stands for, applied before any
# `--set` (which can still change them). The README's "Profiles" paragraph has each one's AR and time.
PROFILES: dict[str, tuple[str, ...]] = {
    # joint mask refinement with the pose check, FPFH matching, verified registration
    "default": (),
    # each view's mask refined on its own and no pose check: about the time per pair of the pipeline
    # before shape matching (0.7x the default's), at about 0.6x the default's AR with predicted masks
    "fast": ("mask_refine=depth",),
    # the paper's pipeline on this model: the network's masks and visual matches, the training-free
    # spectral solver (PointDSC's core; the paper's PointDSC needs its weights), no verification, no ICP
    "paper": ("depth_smoothing_mm=0", "mask_refine=none", "matching.descriptor=visual",
              "registration.verify=false", "registration.icp=false", "registration.solver=spectral"),
}


def profile_overrides(name: str | None, prefix: str = "") -> list[str]:
    """The overrides of profile `name` (None: the default's, none), each key behind `prefix` (e.g.
    "pipeline." for an evaluation config)."""
    if name is None:
        return []
    if name not in PROFILES:
        raise OryonInputError(f"unknown profile {name!r}; known: {', '.join(PROFILES)}")
    return [prefix + o for o in PROFILES[name]]


def _convert(value: str, typ):
    origin = typing.get_origin(typ)
    if typ is bool:  # words only: a number for a switch is more likely a slip than a choice
        if value.lower() in ("true", "yes", "on"):
            return True
        if value.lower() in ("false", "no", "off"):
            return False
        raise ValueError(value)
    if typ in (int, float, str):
        return typ(value)
    if origin in (list, tuple) or typ in (list, tuple):
        return json.loads(value)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value.lower() in ("none", "null"):
            return None
        return _convert(value, args[0])
    if typing.get_origin(typ) is typing.Literal:
        if value not in typing.get_args(typ):
            raise ValueError(value)
        return value
    return json.loads(value)


def apply_overrides(cfg, overrides: list[str]):
    """Set nested dataclass fields from ``"a.b=value"`` strings; unknown keys are an input error."""
    for item in overrides or []:
        if "=" not in item:
            raise OryonInputError(f"override must look like key=value, got {item!r}")
        key, value = item.split("=", 1)
        target, parts = cfg, key.strip().split(".")
        for p in parts[:-1]:
            if not dataclasses.is_dataclass(getattr(target, p, None)):
                raise OryonInputError(f"unknown config section {p!r} in {key!r}")
            target = getattr(target, p)
        names = {f.name: f for f in dataclasses.fields(target)}
        if parts[-1] not in names:
            raise OryonInputError(f"unknown config key {key!r}; known: {', '.join(sorted(names))}")
        hints = typing.get_type_hints(type(target))
        if dataclasses.is_dataclass(hints[parts[-1]]):
            raise OryonInputError(f"{key!r} is a section: set its fields one by one, e.g. {key}.FIELD=VALUE")
        try:
            converted = _convert(value, hints[parts[-1]])
        except (ValueError, json.JSONDecodeError):
            expected = "true or false" if hints[parts[-1]] is bool else str(hints[parts[-1]]).replace("<class '", "").rstrip("'>")
            raise OryonInputError(f"bad value {value!r} for {key} (expected {expected})") from None
        check_setting(key.strip(), converted, hints[parts[-1]], names[parts[-1]].metadata)
        setattr(target, parts[-1], converted)
        if hasattr(target, "__post_init__"):  # re-run the section's own checks
            target.__post_init__()
    return cfg


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)
