"""`oryon demo`: the full pipeline on the bundled example pair (held-out object, two scenes).

The example lives in ``oryon/assets/example/``: ``anchor_rgb.png``, ``anchor_depth.png``,
``query_rgb.png``, ``query_depth.png`` (uint16, value x depth_scale = mm), ``*_camera.json`` (a BOP
scene_camera entry per view), ``*_mask_gt.png`` (GT visible masks) and ``example.json`` (prompt, GT
relative pose, GT anchor model pose, and the object's model points for the picture). Made by ``scripts/make_example.py``.
"""
from __future__ import annotations

import json
import time
from importlib import resources
from pathlib import Path

import numpy as np

from oryon.data.view import load_view
from oryon.geometry import rotation_error_deg


def example_dir() -> Path:
    return Path(str(resources.files("oryon") / "assets" / "example"))


def load_example():
    """The bundled pair: (anchor View, query View, info dict with 'prompt', 'T_aq_gt', 'masks_gt', ...)."""
    from oryon.data.images import read_mask

    d = example_dir()
    info = json.loads((d / "example.json").read_text())
    info["masks_gt"] = (read_mask(d / "anchor_mask_gt.png"), read_mask(d / "query_mask_gt.png"))
    anchor = load_view(d / "anchor_rgb.png", d / "anchor_depth.png", d / "anchor_camera.json", name="anchor")
    query = load_view(d / "query_rgb.png", d / "query_depth.png", d / "query_camera.json", name="query")
    return anchor, query, info


def pose_error(T_est: np.ndarray, T_gt: np.ndarray, centre_a: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in mm at the object's centre in the anchor)."""
    r = rotation_error_deg(T_est[:3, :3], T_gt[:3, :3])
    t = float(np.linalg.norm((T_est[:3, :3] @ centre_a + T_est[:3, 3]) - (T_gt[:3, :3] @ centre_a + T_gt[:3, 3])))
    return r, t


def run_demo(out_dir: str | Path = "oryon-demo", model: str = "lite", overrides: list[str] | None = None,
             profile: str | None = None) -> int:
    from oryon.pipeline import OryonPipeline, write_outputs

    anchor, query, info = load_example()
    prompt = info["prompt"]
    print(f"example pair: prompt {prompt!r}, images {anchor.size[1]}x{anchor.size[0]}")
    t0 = time.perf_counter()
    pipe = OryonPipeline.from_pretrained(model, overrides=overrides, profile=profile)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = pipe(anchor, query, prompt)
    t_run = time.perf_counter() - t0
    T_gt = np.asarray(info["T_aq_gt"])
    T_m2c_a = np.asarray(info["T_m2c_anchor"])
    write_outputs(out_dir, anchor, query, prompt, result, model_points=np.asarray(info["model_points"]),
                  T_m2c_anchor=T_m2c_a, T_gt=T_gt)
    print(f"model loaded in {t_load:.1f} s, pose estimated in {t_run:.2f} s "
          f"({', '.join(f'{k} {v:.2f} s' for k, v in result.timings.items())})")
    if not result.ok:
        print(f"no pose: {result.reason}")
        return 3
    r_err, t_err = pose_error(result.T_aq, T_gt, T_m2c_a[:3, 3])
    print("T_A->Q (mm):\n" + np.array2string(result.T_aq, precision=3, suppress_small=True))
    from oryon.metrics import mask_iou

    ious = [mask_iou(m, g) for m, g in zip((result.mask_a, result.mask_q), info["masks_gt"])]
    print(f"error against GT: rotation {r_err:.2f} deg, translation {t_err:.1f} mm; "
          f"{int(result.inliers.sum())}/{len(result.matches)} inliers, confidence {result.confidence:.2f}; "
          f"mask IoU anchor {ious[0]:.2f}, query {ious[1]:.2f}")
    print(f"pictures in {Path(out_dir).resolve()}: masks.png, matches.png, pose.png, model_at_pose.png")
    return 0
