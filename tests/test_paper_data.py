"""REAL275 -> BOP conversion, Toyota-Light as BOP, and the authors' pair lists, on hand-written fixtures."""
import json
import pickle

import numpy as np
import pytest

from oryon.cli import main
from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs
from oryon.data.paper_pairs import import_pairs
from oryon.data.real275 import convert_real275
from oryon.data.safe_pickle import load_numpy_pickle
from oryon.errors import OryonInputError
from oryon.geometry import relative_pose
from paper_fixtures import (NOCS_MODELS, TYOL_OBJECTS, nocs_poses, tyol_poses, write_nocs, write_oryon_data,
                            write_tyol)


@pytest.fixture(scope="module")
def nocs_src(tmp_path_factory):
    return write_nocs(tmp_path_factory.mktemp("nocs"))


@pytest.fixture(scope="module")
def real275(nocs_src, tmp_path_factory):
    out = tmp_path_factory.mktemp("real275_bop")
    summary = convert_real275(nocs_src, out, progress=False)
    assert summary == {"objects": 2, "scenes": 2, "images": 4, "out": str(out)}
    return out


def test_real275_models_are_mm_with_the_authors_symmetries(real275):
    ds = BopDataset(real275, "test")
    names = {i: o["model_name"] for i, o in ds.objects.items()}
    assert names == {1: "bottle_test_norm", 2: "mug_test_norm"}          # sorted model names from 1
    for obj_id, name in names.items():
        size_mm = np.asarray(NOCS_MODELS[name]) * 1000
        np.testing.assert_allclose(np.ptp(ds.model(obj_id).vertices, axis=0), size_mm, atol=1e-6)
        np.testing.assert_allclose(ds.models_info[obj_id]["diameter"], np.linalg.norm(size_mm), rtol=1e-9)
    assert ds.models_info[1]["symmetries_continuous"] == [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    assert "symmetries_continuous" not in ds.models_info[2]                # mugs have a handle


def test_real275_poses_masks_depth_and_camera(real275, nocs_src):
    ds = BopDataset(real275, "test")
    assert ds.scene_ids() == [1, 2] and ds.image_ids(1) == [0, 1]
    for scene, im in ((1, 0), (1, 1), (2, 1)):
        truth = nocs_poses(scene, im)
        anns = ds.gt(scene, im)
        # the absent instance of (1, 1) is skipped, and the poses stay with their objects
        assert [a["obj_id"] for a in anns] == [1, 2]
        for a, name in zip(anns, ("bottle_test_norm", "mug_test_norm")):
            np.testing.assert_allclose(a["T_m2c"], truth[name], atol=1e-9)   # scale removed, metres -> mm
        view = ds.view(scene, im)
        np.testing.assert_array_equal(view.K, [[591.0125, 0, 322.525], [0, 590.16775, 244.11084], [0, 0, 1]])
        import cv2
        raw = cv2.imread(str(nocs_src / "real_test" / f"scene_{scene}" / f"{im:04d}_mask.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(ds.mask_visib(scene, im, 0), raw == 3)
        np.testing.assert_array_equal(ds.mask_visib(scene, im, 1), raw == 1)
        on_mug = ds.mask_visib(scene, im, 1)
        assert 550 < np.median(view.depth[on_mug]) < 700                   # mm, as NOCS stores it
        assert ds.gt_info(scene, im)[1]["px_count_visib"] == on_mug.sum()


def test_real275_conversion_refuses_bad_input(tmp_path, nocs_src):
    with pytest.raises(OryonInputError, match="not a REAL275 folder"):
        convert_real275(tmp_path, tmp_path / "out", progress=False)
    src = write_nocs(tmp_path / "evil", images={1: [0]})
    gt = src / "gts" / "real_test" / "results_real_test_scene_1_0000.pkl"

    class Hostile:
        def __reduce__(self):
            import os
            return (os.getcwd, ())
    gt.write_bytes(pickle.dumps({"gt_RTs": Hostile()}))
    with pytest.raises(OryonInputError, match="not a plain pickle of numpy arrays.*posix.getcwd|refusing"):
        convert_real275(src, tmp_path / "out2", progress=False)
    gt.write_bytes(pickle.dumps({"gt_RTs": np.eye(4)[None]}, protocol=2))   # one pose, two instances
    with pytest.raises(OryonInputError, match="1 poses for 2 instances"):
        convert_real275(src, tmp_path / "out3", progress=False)


def test_safe_pickle_reads_numpy_and_builtins(tmp_path):
    value = {"gt_RTs": np.arange(32.0).reshape(2, 4, 4), "ids": np.array([1, 6]), "name": "x", "n": (1, 2.5)}
    (tmp_path / "a.pkl").write_bytes(pickle.dumps(value, protocol=2))
    back = load_numpy_pickle(tmp_path / "a.pkl")
    np.testing.assert_array_equal(back["gt_RTs"], value["gt_RTs"])
    assert back["name"] == "x" and back["n"] == (1, 2.5)


def test_tyol_is_read_as_bop(tmp_path):
    root = write_tyol(tmp_path / "tyol")
    ds = BopDataset(root, "test")
    view = ds.view(1, 1)
    m = ds.mask_visib(1, 1, 0)
    assert m.sum() > 500
    truth = tyol_poses(1, 1)[1]
    assert abs(np.median(view.depth[m]) - truth[2, 3]) < 80                # depth_scale 0.1 applied
    np.testing.assert_allclose(ds.gt(1, 1)[0]["T_m2c"], truth, atol=1e-6)
    assert ds.models_info[4]["symmetries_discrete"]


def test_import_pairs_for_both_datasets(tmp_path, real275):
    zip_path = write_oryon_data(tmp_path / "oryon_data.zip")
    out = tmp_path / "real275_pairs.json"
    summary = import_pairs(zip_path, "real275", real275, out=out)
    assert summary["split"] == "cross_scene_test" and summary["pairs"] == 3
    pairs = load_pairs(out)
    p = pairs[0]                                        # "1 0, 2 1, 6 mug_test_norm"
    assert (p.obj_id, p.scene_a, p.im_a, p.scene_q, p.im_q, p.gt_idx_a) == (2, 1, 0, 2, 1, 1)
    assert p.prompt == "white ceramic mug"
    truth_a, truth_q = nocs_poses(1, 0)["mug_test_norm"], nocs_poses(2, 1)["mug_test_norm"]
    np.testing.assert_allclose(p.T_aq, relative_pose(truth_a, truth_q), atol=1e-9)
    objects = json.loads((real275 / "models" / "objects.json").read_text())
    assert objects["2"]["misleading"] == "black metal mug" and objects["2"]["model_name"] == "mug_test_norm"

    tyol = write_tyol(tmp_path / "tyol")
    assert main(["import-pairs", str(zip_path), "--dataset", "tyol", "--root", str(tyol)]) == 0
    pairs = load_pairs(tyol / "pairs" / "test.json")
    assert [(q.obj_id, q.gt_idx_a, q.prompt) for q in pairs] == [(4, 1, "long wooden stick"), (1, 0, "brown cardboard box")]
    np.testing.assert_allclose(pairs[1].T_aq, relative_pose(tyol_poses(2, 1)[1], tyol_poses(1, 1)[1]), atol=1e-6)
    assert set(TYOL_OBJECTS) == {q.obj_id for q in pairs}


def test_import_pairs_refuses_mismatches(tmp_path, real275, capsys):
    import zipfile
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("datasets/toyl/models_name.json", json.dumps({"1": ["box", "brown"]}))
        z.writestr("datasets/toyl/fixed_split/cross_scene_test/instance_list.txt", "cross_scene_test, 1 0, 2 0, 9\n")
    tyol = write_tyol(tmp_path / "tyol")
    assert main(["import-pairs", str(bad), "--dataset", "tyol", "--root", str(tyol)]) == 2
    assert "object '9' is not in" in capsys.readouterr().err
    with pytest.raises(OryonInputError, match="no split 'train'"):
        import_pairs(bad, "tyol", tyol, split="train")
    with pytest.raises(OryonInputError, match="neither oryon_data.zip"):
        import_pairs(tmp_path / "missing.zip", "tyol", tyol)
