"""Depth-aware mask refinement on a rendered scene where objects touch each other and the table."""
import numpy as np
import pytest

from conftest import requires_catalogs
from oryon.config import PipelineConfig, apply_overrides
from oryon.data import bop
from oryon.data.assets import load_render_model
from oryon.data.rendering import Renderer
from oryon.data.scenes import SceneSpec, SynthConfig, build_room, render_scene, sample_lighting
from oryon.data.view import View
from oryon.errors import OryonInputError
from oryon.geometry import axis_angle_to_R, invert_T, look_at, make_K, make_T
from oryon.mask_refine import MaskRefineConfig, refine_mask, rgbd_segments
from oryon.metrics import mask_iou

CFG = SynthConfig(width=320, height=240, shadows=False)


def _touching_scene(models_dir, ids, elevation_deg, azimuth_deg, seed=0):
    """Objects `ids` in a row along x on the table, each footprint touching the next; one view of them.

    Returns the SceneView (rgb, depth, K, visible masks per object)."""
    info = bop.read_models_info(models_dir / "models_info.json")
    sizes = [np.array([info[i]["size_x"], info[i]["size_y"], info[i]["size_z"]]) for i in ids]
    x, poses = 0.0, []
    for s in sizes:
        poses.append(make_T(np.eye(3), [x + s[0] / 2, 0.0, s[2] / 2]))
        x += s[0]  # the next one starts where this one ends: the footprints touch
    for T in poses:
        T[0, 3] -= x / 2
    rng = np.random.default_rng(seed)
    room, table = build_room(rng, CFG)
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    target = np.array([0.0, 0.0, 40.0])
    eye = target + 450.0 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    K = make_K(300.0, 300.0, (CFG.width - 1) / 2, (CFG.height - 1) / 2)
    spec = SceneSpec(list(ids), poses, room, table, sample_lighting(rng), K, [invert_T(look_at(eye, target))])
    render = {i: load_render_model(models_dir, i) for i in ids}
    depth_models = {i: bop._load_mesh(str(bop.model_path(models_dir, i))) for i in ids}
    return render_scene(spec, render, depth_models, CFG, rng, Renderer())[0]


@pytest.fixture(scope="module")
def scene(catalog_models):
    # mug (1), medicine box (3), bottle (4) side by side, touching, seen from the front and above
    return _touching_scene(catalog_models, [1, 3, 4], elevation_deg=35.0, azimuth_deg=-90.0)


def _partial_blob(mask: np.ndarray, keep_fraction: float) -> np.ndarray:
    """A probability map that covers only the left `keep_fraction` of the mask's columns (0.9 there,
    0.05 elsewhere): the network found part of the object."""
    cols = np.nonzero(mask.any(axis=0))[0]
    cut = cols[0] + keep_fraction * (cols[-1] - cols[0])
    prob = np.full(mask.shape, 0.05, np.float32)
    prob[mask & (np.arange(mask.shape[1])[None, :] <= cut)] = 0.9
    return prob


pytestmark = requires_catalogs
