"""BOP reader on a hand-made fixture written to the published format, and writer round trips."""
import json

import cv2
import numpy as np
import pytest

from oryon.data import bop, images
from oryon.io import read_json
from oryon.errors import OryonInputError

# A 40 mm cube as an ASCII PLY, as BOP ships models (mm, origin at the box centre).
CUBE_PLY = """ply
format ascii 1.0
element vertex 8
property float x
property float y
property float z
element face 12
property list uchar int vertex_indices
end_header
-20 -20 -20
20 -20 -20
20 20 -20
-20 20 -20
-20 -20 20
20 -20 20
20 20 20
-20 20 20
3 0 2 1
3 0 3 2
3 4 5 6
3 4 6 7
3 0 1 5
3 0 5 4
3 2 3 7
3 2 7 6
3 1 2 6
3 1 6 5
3 0 4 7
3 0 7 3
"""


@pytest.fixture()
def tyol_like(tmp_path):
    """Toyota-Light-like layout: test/000001 with two images, depth_scale 0.1, JPG rgb, gray absent."""
    root = tmp_path / "tyol"
    (root / "models").mkdir(parents=True)
    (root / "models" / "obj_000003.ply").write_text(CUBE_PLY)
    (root / "models" / "models_info.json").write_text(json.dumps({
        "3": {"diameter": 69.282, "min_x": -20.0, "min_y": -20.0, "min_z": -20.0,
              "size_x": 40.0, "size_y": 40.0, "size_z": 40.0,
              "symmetries_discrete": [[0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}}))
    scene = root / "test" / "000001"
    for d in ("rgb", "depth", "mask", "mask_visib"):
        (scene / d).mkdir(parents=True)
    (scene / "scene_camera.json").write_text(json.dumps({
        "0": {"cam_K": [600.0, 0.0, 319.5, 0.0, 601.0, 239.5, 0.0, 0.0, 1.0], "depth_scale": 0.1,
              "cam_R_w2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_w2c": [0, 0, 0]},
        "7": {"cam_K": [600.0, 0.0, 319.5, 0.0, 601.0, 239.5, 0.0, 0.0, 1.0], "depth_scale": 0.1}}))
    (scene / "scene_gt.json").write_text(json.dumps({
        "0": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [10.0, -5.0, 700.0], "obj_id": 3}],
        "7": [{"cam_R_m2c": [0, -1, 0, 1, 0, 0, 0, 0, 1], "cam_t_m2c": [0.0, 0.0, 650.0], "obj_id": 3}]}))
    (scene / "scene_gt_info.json").write_text(json.dumps({
        "0": [{"bbox_obj": [300, 220, 40, 40], "bbox_visib": [300, 220, 40, 40], "px_count_all": 1600,
               "px_count_valid": 1600, "px_count_visib": 1600, "visib_fract": 1.0}]}))
    depth = np.zeros((480, 640), np.uint16)
    depth[220:260, 300:340] = 6800  # 680 mm at depth_scale 0.1
    mask = np.zeros((480, 640), np.uint8)
    mask[220:260, 300:340] = 255
    for im in (0, 7):
        cv2.imwrite(str(scene / "rgb" / f"{im:06d}.jpg"), np.full((480, 640, 3), (10, 20, 200), np.uint8))
        cv2.imwrite(str(scene / "depth" / f"{im:06d}.png"), depth)
        cv2.imwrite(str(scene / "mask" / f"{im:06d}_000000.png"), mask)
        cv2.imwrite(str(scene / "mask_visib" / f"{im:06d}_000000.png"), mask)
    return root


def test_reads_published_layout(tyol_like):
    ds = bop.BopDataset(tyol_like, "test")
    assert ds.scene_ids() == [1]
    assert ds.image_ids(1) == [0, 7]
    assert ds.models_info[3]["diameter"] == pytest.approx(69.282)
    cam = ds.camera(1, 0)
    assert cam["cam_K"][1, 1] == 601.0 and cam["depth_scale"] == 0.1
    assert np.allclose(cam["T_w2c"], np.eye(4))
    gt = ds.gt(1, 7)[0]
    assert gt["obj_id"] == 3 and gt["T_m2c"][2, 3] == 650.0 and gt["T_m2c"][0, 1] == -1
    view = ds.view(1, 0)
    assert view.rgb.shape == (480, 640, 3) and view.rgb[0, 0, 0] > 150  # BGR on disk -> RGB
    assert view.depth[230, 310] == pytest.approx(680.0) and view.depth[0, 0] == 0
    assert ds.mask_visib(1, 7, 0).sum() == 1600
    assert ds.gt_info(1, 0)[0]["visib_fract"] == 1.0 and ds.gt_info(1, 7) == []
    mesh = ds.model(3)
    assert len(mesh.vertices) == 8 and np.allclose(mesh.bounds, [[-20] * 3, [20] * 3])
    assert ds.object_name(3) == "object 3"


def test_writer_round_trip(tmp_path):
    sd = bop.scene_dir(tmp_path, "test", 4)
    T = np.eye(4)
    T[:3, 3] = [1.5, 2.5, 800.0]
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    bop.write_scene_camera(sd, {2: {"cam_K": K, "depth_scale": 0.1}})
    bop.write_scene_gt(sd, {2: [{"obj_id": 5, "T_m2c": T}]})
    depth = np.random.default_rng(0).uniform(300, 1500, (48, 64)).astype(np.float32)
    images.write_depth(bop.image_path(sd, "depth", 2), depth, 0.1)
    back = images.read_depth(bop.image_path(sd, "depth", 2), 0.1)
    assert np.abs(back - depth).max() <= 0.05 + 1e-4
    assert np.allclose(bop.read_scene_gt(sd)[2][0]["T_m2c"], T)
    assert np.allclose(bop.read_scene_camera(sd)[2]["cam_K"], K)
    assert not list(sd.glob(".*")), "atomic writes leave no temp files"


def test_model_info_and_gt_info():
    v = np.array([[0, 0, 0], [30, 0, 0], [0, 40, 0], [0, 0, 0.0]])
    info = bop.compute_model_info(v)
    assert info["diameter"] == pytest.approx(50.0) and info["size_y"] == 40.0
    mask = np.zeros((10, 10), bool)
    mask[2:6, 3:5] = True
    visib = mask.copy()
    visib[2] = False
    e = bop.gt_info_entry(mask, visib, np.ones((10, 10)))
    assert e["bbox_obj"] == [3, 2, 2, 4] and e["visib_fract"] == pytest.approx(0.75)


def test_malformed_inputs(tmp_path):
    (tmp_path / "test").mkdir()
    with pytest.raises(OryonInputError, match="no split"):
        bop.BopDataset(tmp_path, "val")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(OryonInputError, match="malformed JSON"):
        read_json(bad)
    with pytest.raises(OryonInputError, match="cam_K"):
        bop.parse_scene_camera({"depth_scale": 1.0})
