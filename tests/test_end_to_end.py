"""End to end on real renders: the evaluation runner, `oryon estimate` = `oryon evaluate`, the demo pose,
and failures reported as results."""
import json

import numpy as np
import pytest

from oryon.cli import main
from conftest import requires_catalogs
from oryon.data import synth
from oryon.data.bop import BopDataset, image_path
from oryon.io import write_json_atomic
from oryon.data.pairs import load_pairs, pairs_path
from oryon.data.scenes import SynthConfig
from oryon.demo import load_example, pose_error
from oryon.evaluation.runner import EvalConfig, evaluate
from oryon.matching import Matches
from oryon.pipeline import OryonPipeline, solve_pose, write_outputs

pytestmark = requires_catalogs
CFG = SynthConfig(width=320, height=240, views_per_scene=2, objects_per_scene=(3, 3), min_scenes=3,
                  pairs_per_scene=2, min_matches_train=20, min_px_visib=50, layout_radius_mm=200)


@pytest.fixture(scope="module")
def dataset(catalog_models, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    synth.synthesize(out, "train", 3, seed=5, config=CFG, progress=False, models_from=catalog_models)
    return out


@pytest.fixture(scope="module")
def pipe():
    return OryonPipeline.from_pretrained("lite")


def test_evaluate_gt_corr_is_an_upper_bound_and_resumes(dataset, tmp_path):
    cfg = EvalConfig(method="gt-corr", prior="oracle", workers=1)
    summary = evaluate(dataset, tmp_path, cfg, split="train", progress=False)
    n = len(load_pairs(pairs_path(dataset, "train")))
    assert summary["n_pairs"] == n and summary["n_failed"] == 0
    assert summary["AR"] > 90 and summary["mIoU"] == pytest.approx(100)
    assert set(summary["seconds_per_stage"]) >= {"matching", "registration", "metrics"}
    files = sorted((tmp_path / "pairs").glob("*.json"))
    record = json.loads(files[0].read_text())
    assert {"pair_id", "obj_id", "T_pred", "T_gt", "AR", "VSD", "MSSD", "MSPD", "ADD", "timings"} <= set(record)
    assert np.allclose(np.array(record["T_pred"]), np.array(record["T_gt"]), atol=5)
    assert (tmp_path / "table.md").read_text().count("GT corr.") == 1
    assert record["mask_outcome"] == {"anchor": "hit", "query": "hit"}  # oracle masks
    assert summary["mask_outcomes"]["views"]["hit"] == 2 * n and "| hit | " in (tmp_path / "table.md").read_text()
    assert (tmp_path / "ar_vs_iou.png").is_file()
    stamps = [f.stat().st_mtime_ns for f in files]
    evaluate(dataset, tmp_path, cfg, split="train", progress=False)
    assert [f.stat().st_mtime_ns for f in files] == stamps, "a rerun resumes instead of recomputing"


def test_estimate_gives_the_pose_of_evaluate(dataset, tmp_path):
    summary = evaluate(dataset, tmp_path / "eval", EvalConfig(method="oryon", workers=1), split="train",
                       progress=False)
    pairs = {p.pair_id: p for p in load_pairs(pairs_path(dataset, "train"))}
    assert summary["n_pairs"] == len(pairs)
    records = [json.loads(f.read_text()) for f in sorted((tmp_path / "eval" / "pairs").glob("*.json"))]
    record = next(r for r in records if r["T_pred"] is not None)  # a pair with a pose (failures: elsewhere)
    pair = pairs[record["pair_id"]]
    ds = BopDataset(dataset, "train")
    args = ["estimate", "--prompt", pair.prompt, "--out", str(tmp_path / "est")]
    for side, scene, im in (("anchor", pair.scene_a, pair.im_a), ("query", pair.scene_q, pair.im_q)):
        cam = ds.camera(scene, im)
        k_file = tmp_path / f"{side}_K.json"
        write_json_atomic(k_file, {"cam_K": cam["cam_K"].reshape(-1).tolist(), "depth_scale": cam["depth_scale"]})
        args += [f"--{side}-rgb", str(image_path(ds.scene_path(scene), "rgb", im)),
                 f"--{side}-depth", str(image_path(ds.scene_path(scene), "depth", im)),
                 f"--{side}-intrinsics", str(k_file)]
    code = main(args)
    pose = json.loads((tmp_path / "est" / "pose.json").read_text())
    assert code == 0
    assert np.allclose(pose["T_aq"], record["T_pred"], atol=1e-6)
    assert (tmp_path / "est" / "matches.png").is_file() and (tmp_path / "est" / "mask_query.png").is_file()


def test_demo_pair_pose_is_correct(pipe, tmp_path):
    anchor, query, info = load_example()
    result = pipe(anchor, query, info["prompt"])
    assert result.ok, result.reason
    r_err, t_err = pose_error(result.T_aq, np.asarray(info["T_aq_gt"]), np.asarray(info["T_m2c_anchor"])[:3, 3])
    assert r_err < 4 and t_err < 8  # README: the shipped model gets it to 1.95 deg and 3.2 mm
    write_outputs(tmp_path, anchor, query, info["prompt"], result, np.asarray(info["model_points"]),
                  np.asarray(info["T_m2c_anchor"]))
    for name in ("pose.json", "masks.png", "matches.png", "pose.png", "model_at_pose.png"):
        assert (tmp_path / name).is_file()


def test_failures_are_results_with_a_reason(pipe):
    anchor, query, info = load_example()
    empty = np.zeros(anchor.size, bool)
    result = pipe(anchor, query, info["prompt"], masks=(empty, empty))
    assert not result.ok and "object not found in the anchor" in result.reason
    two = Matches(np.array([[300.0, 200], [310, 210]]), np.array([[300.0, 200], [310, 210]]), np.ones(2))
    result = solve_pose(two, anchor, query, empty, empty, pipe.cfg)
    assert not result.ok and "too few" in result.reason


def test_train_command_writes_a_loadable_checkpoint_and_resumes(dataset, tmp_path):
    from oryon.model import load_checkpoint
    from oryon.training.train import TrainConfig, train

    cfg = TrainConfig(epochs=1, batch_size=2, num_matches=32, limit=3)
    ckpt = train(dataset, tmp_path, cfg, split="train", progress=False)
    log = json.loads((tmp_path / "train_log.json").read_text())
    assert log["pairs"] >= 1 and log["steps"] >= 1 and (tmp_path / "last.ckpt").is_file()
    model = load_checkpoint(ckpt, load_encoders=False)
    assert model.num_trainable_parameters() == log["trainable_parameters"]
    cfg.epochs = 2  # resumes from last.ckpt and trains one more epoch
    train(dataset, tmp_path, cfg, split="train", progress=False)
    assert json.loads((tmp_path / "train_log.json").read_text())["steps"] > log["steps"]


def test_user_mesh_becomes_a_benchmark(tmp_path):
    """`oryon add-object` -> `oryon synth --models` -> `oryon evaluate`, with a user's own mesh (metres)."""
    import trimesh

    mesh = trimesh.creation.box((0.08, 0.05, 0.12))
    mesh.visual.vertex_colors = [200, 30, 30, 255]
    mesh.export(tmp_path / "box.ply")
    models, data = tmp_path / "models", tmp_path / "bench"
    assert main(["add-object", str(tmp_path / "box.ply"), "--models", str(models), "--name", "Red box",
                 "--description", "small red box", "--scale-to-mm", "1000"]) == 0
    info = json.loads((models / "models_info.json").read_text())["1"]
    assert info["size_z"] == pytest.approx(120, abs=0.01)
    assert main(["synth", str(data), "--split", "test", "--pairs", "2", "--models", str(models), "--set", "width=320",
                 "--set", "height=240", "--set", "objects_per_scene=[1,1]"]) == 0
    assert main(["evaluate", str(data), "--method", "gt-corr", "--prior", "oracle", "--out", str(tmp_path / "ev"),
                 "--workers", "1"]) == 0
    assert json.loads((tmp_path / "ev" / "summary.json").read_text())["AR"] > 90
