"""Reliability: images of different sizes end to end, outputs written as one set, and a corpus of
malformed inputs and faults across estimate, evaluate, synth, train and doctor, each answered with exit
code 2, exactly one line on stderr, no traceback and no partial output."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import oryon
from oryon.cli import main
from oryon.demo import example_dir, load_example
from oryon.pipeline import OUTPUT_FILES, write_outputs
from tiny_data import SYNTH_ARGS, make_dataset, make_models

SRC = str(Path(oryon.__file__).resolve().parents[1])


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture()
def files(tmp_path):
    """The bundled example pair, with a query resized to 3/4 (another camera) that tests may break."""
    d = tmp_path / "in"
    d.mkdir()
    for f in example_dir().iterdir():
        shutil.copy(f, d / f.name)
    s = 0.75
    rgb, depth = cv2.imread(str(d / "query_rgb.png")), cv2.imread(str(d / "query_depth.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(d / "query_rgb.png"), cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(d / "query_depth.png"), cv2.resize(depth, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST))
    cam = json.loads((d / "query_camera.json").read_text())
    K = np.asarray(cam["cam_K"]).reshape(3, 3)
    K[:2] *= s
    cam["cam_K"] = K.reshape(-1).tolist()
    (d / "query_camera.json").write_text(json.dumps(cam))
    return d


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    models = make_models(root)
    return make_dataset(root, models), models


def estimate_args(d, out, **changes):
    args = {"--anchor-rgb": d / "anchor_rgb.png", "--anchor-depth": d / "anchor_depth.png",
            "--anchor-intrinsics": d / "anchor_camera.json", "--query-rgb": d / "query_rgb.png",
            "--query-depth": d / "query_depth.png", "--query-intrinsics": d / "query_camera.json",
            "--prompt": "large black woman shoes", "--out": out}
    args.update(changes)
    return ["estimate"] + [str(x) for kv in args.items() for x in kv]


def files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


def run_error(capsys, argv) -> str:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert code == 2, err
    assert len(lines) == 1 and ": error: " in lines[0] and "Traceback" not in err, err
    return lines[0]


# ----------------------------------------------------------------------------- different sizes, output sets


def test_estimate_with_views_of_different_sizes(files, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(estimate_args(files, out)) == 0
    pose = json.loads((out / "pose.json").read_text())
    assert pose["T_aq"] is not None and pose["n_inliers"] >= 6
    masks, matches = cv2.imread(str(out / "masks.png")), cv2.imread(str(out / "matches.png"))
    assert masks.shape[:2] == (480, 640 + 480) and matches.shape[:2] == (480, 640 + 480)
    assert cv2.imread(str(out / "mask_query.png")).shape[:2] == (360, 480)
    assert cv2.imread(str(out / "pose.png")) is not None
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_failed_run_replaces_the_pictures_of_a_successful_one(tmp_path):
    anchor, query, info = load_example()
    from oryon.pipeline import OryonPipeline

    pipe = OryonPipeline.from_pretrained("lite")
    result = pipe(anchor, query, info["prompt"], masks=info["masks_gt"])
    assert result.ok
    out = tmp_path / "out"
    (out / "notes.txt").parent.mkdir()
    (out / "notes.txt").write_text("mine")
    write_outputs(out, anchor, query, info["prompt"], result, model_points=np.asarray(info["model_points"]),
                  T_m2c_anchor=np.asarray(info["T_m2c_anchor"]))
    assert {"pose.png", "model_at_pose.png"} <= set(files_under(out))
    failed = pipe(anchor, query, info["prompt"], masks=(np.zeros_like(info["masks_gt"][0]), info["masks_gt"][1]))
    assert not failed.ok
    write_outputs(out, anchor, query, info["prompt"], failed)
    names = set(files_under(out))
    assert "pose.png" not in names and "model_at_pose.png" not in names and "notes.txt" in names
    assert json.loads((out / "pose.json").read_text())["T_aq"] is None
    assert names - {"notes.txt"} <= set(OUTPUT_FILES)


def test_a_failing_write_keeps_the_earlier_set(tmp_path, monkeypatch):
    from oryon import visualization

    anchor, query, info = load_example()
    from oryon.pipeline import OryonPipeline

    result = OryonPipeline.from_pretrained("lite")(anchor, query, info["prompt"], masks=info["masks_gt"])
    out = tmp_path / "out"
    write_outputs(out, anchor, query, info["prompt"], result)
    before = {n: (out / n).read_bytes() for n in files_under(out)}

    def full_disk(path, image):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(visualization, "save_png", full_disk)
    with pytest.raises(oryon.errors.OryonInputError, match="No space left"):
        write_outputs(out, anchor, query, "another prompt", result)
    assert {n: (out / n).read_bytes() for n in files_under(out)} == before


# ----------------------------------------------------------------------------- the corpus


def _w(path: Path, content) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def _png(path: Path, array) -> Path:
    cv2.imwrite(str(path), array)
    return path


def _truncated_checkpoint(d: Path) -> Path:
    data = (Path(oryon.__file__).parent / "checkpoints" / "oryon-lite.safetensors").read_bytes()
    return _w(d / "cut.safetensors", data[: len(data) // 3])


K9 = [600, 0, 320, 0, 600, 240, 0, 0, 1]
# name -> (changes to the estimate arguments given the input folder, extra --set overrides, expected text)
ESTIMATE = {
    "8-bit depth": (lambda d: {"--anchor-depth": _png(d / "d8.png", np.full((480, 640), 90, np.uint8))}, [], "8-bit"),
    "float depth": (lambda d: {"--anchor-depth": _png(d / "d.tiff", np.ones((480, 640), np.float32))}, [],
                    "floating point"),
    "focal 1e300": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", {"fx": 1e300, "fy": 1e300, "cx": 320, "cy": 240})},
                    [], "implausible"),
    "focal true": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", {"fx": True, "fy": 600, "cx": 320, "cy": 240})},
                   [], "must be numbers"),
    "matrix of booleans": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", [True] * 9)}, [], "must be numbers"),
    "focal as text": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", {"fx": "600", "fy": 600, "cx": 320, "cy": 240})},
                      [], "must be numbers"),
    "NaN focal": (lambda d: {"--query-intrinsics": _w(d / "k.json", '{"fx": NaN, "fy": 600, "cx": 320, "cy": 240}')},
                  [], "NaN"),
    "Infinity": (lambda d: {"--query-intrinsics": _w(d / "k.json", "[1e999, 0, 320, 0, 600, 240, 0, 0, 1]")}, [],
                 "NaN or infinite"),
    "deeply nested JSON": (lambda d: {"--query-intrinsics": _w(d / "k.json", "[" * 100000 + "]" * 100000)}, [],
                           "nested too deeply"),
    "nested lists": (lambda d: {"--query-intrinsics": _w(d / "k.json", [[[[600]]], 0, 320, 0, 600, 240, 0, 0, 1])}, [],
                     "must be numbers"),
    "JSON null": (lambda d: {"--query-intrinsics": _w(d / "k.json", "null")}, [], "must be numbers"),
    "JSON string": (lambda d: {"--query-intrinsics": _w(d / "k.json", '"600 0 320"')}, [], "must be numbers"),
    "K as text": (lambda d: {"--query-intrinsics": _w(d / "k.json", {"K": "abc"})}, [], "must be numbers"),
    "huge intrinsics file": (lambda d: {"--query-intrinsics": _w(d / "k.json", " " * (2 << 20) + "[]")}, [],
                             "far too big"),
    "depth_scale true": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", {"cam_K": K9, "depth_scale": True})}, [],
                         "depth_scale must be a number"),
    "depth_scale list": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", {"cam_K": K9, "depth_scale": [1]})}, [],
                         "depth_scale must be a number"),
    "zero depth scale": (lambda d: {"--anchor-intrinsics": _w(d / "k.json", {"cam_K": K9, "depth_scale": 0})}, [],
                         "depth scale must be positive"),
    "NaN depth scale flag": (lambda d: {"--query-depth-scale": "nan"}, [], "depth scale must be positive"),
    "depth scale not a number": (lambda d: {"--query-depth-scale": "deep"}, [], "invalid float value"),
    "principal point 1e300": (lambda d: {"--query-intrinsics": _w(d / "k.json", {"fx": 600, "fy": 600, "cx": 1e300, "cy": 240})},
                              [], "implausible"),
    "rgb is text": (lambda d: {"--anchor-rgb": _w(d / "x.png", "not a picture")}, [], "cannot read image"),
    "rgb is empty": (lambda d: {"--anchor-rgb": _w(d / "x.png", b"")}, [], "cannot read image"),
    "rgb is a folder": (lambda d: {"--anchor-rgb": d}, [], "not found"),
    "depth is text": (lambda d: {"--query-depth": _w(d / "x.png", "0 0 0")}, [], "cannot read depth"),
    "tiny images": (lambda d: {"--query-rgb": _png(d / "t.png", np.zeros((8, 8, 3), np.uint8)),
                               "--query-depth": _png(d / "td.png", np.full((8, 8), 9000, np.uint16))}, [], "at least"),
    "depth smaller than rgb": (lambda d: {"--query-depth": _png(d / "s.png", np.full((100, 100), 9000, np.uint16))},
                               [], "does not match"),
    "JSON with trailing text": (lambda d: {"--query-intrinsics": _w(d / "k.json", '{"fx": 600} and more')}, [],
                                "neither JSON nor"),
    "empty depth": (lambda d: {"--query-depth": _png(d / "z.png", np.zeros((360, 480), np.uint16))}, [], "empty"),
    "prompt not UTF-8": (lambda d: {"--prompt": "mug \udcff"}, [], "not valid UTF-8"),
    "prompt with NUL": (lambda d: {"--prompt": "mug\x00"}, [], "control characters"),
    "prompt with newline": (lambda d: {"--prompt": "red\nmug"}, [], "control characters"),
    "prompt far too long": (lambda d: {"--prompt": "mug " * 400}, [], "characters"),
    "blank prompt": (lambda d: {"--prompt": " \t "}, [], "prompt is empty"),
    "truncated checkpoint": (lambda d: {"--model": _truncated_checkpoint(d)}, [], "corrupt or truncated"),
    "garbage checkpoint": (lambda d: {"--model": _w(d / "g.safetensors", b"\xff" * 64)}, [], "corrupt or truncated"),
    "empty checkpoint": (lambda d: {"--model": _w(d / "e.safetensors", b"")}, [], "corrupt or truncated"),
    "pickle as checkpoint": (lambda d: {"--model": _w(d / "p.pt", b"\x80\x04K\x01.")}, [],
                             "must be an existing .safetensors"),
    "checkpoint setting corrupt": (lambda d: {"--set": f"checkpoint={_truncated_checkpoint(d)}"}, [],
                                   "corrupt or truncated"),
    "device cuda": (lambda d: {}, ["device=cuda:7"], "device"),
    "device nonsense": (lambda d: {}, ["device=banana"], "not a device"),
    "negative max_matches": (lambda d: {}, ["matching.max_matches=-1"], ">= 1"),
    "mask_threshold 2": (lambda d: {}, ["mask_threshold=2"], "< 1.0"),
    "mask_threshold nan": (lambda d: {}, ["mask_threshold=nan"], "finite"),
    "boolean as number": (lambda d: {}, ["matching.mutual=1"], "true or false"),
    "boolean as word": (lambda d: {}, ["registration.icp=maybe"], "true or false"),
    "int as float": (lambda d: {}, ["matching.max_matches=2.5"], "bad value"),
    "min_inliers 0": (lambda d: {}, ["min_inliers=0"], ">= 3"),
    "max_dist above 1": (lambda d: {}, ["matching.max_dist=1.5"], "<= 1.0"),
    "negative inlier threshold": (lambda d: {}, ["registration.inlier_threshold=-10"], "> 0.0"),
    "icp trim 0": (lambda d: {}, ["registration.icp_trim_ratio=0"], "> 0.0"),
    "ransac zero iterations": (lambda d: {}, ["registration.ransac_iterations=0"], ">= 1"),
    "unknown section": (lambda d: {}, ["nope.x=1"], "unknown config section"),
    "out is a file": (lambda d: {"--out": _w(d / "afile", "x")}, [], "is a file"),
    "out under a file": (lambda d: {"--out": _w(d / "afile", "x") / "sub"}, [], "lies under the file"),
    "missing argument": (lambda d: {"--prompt": None}, [], "required"),
}


@pytest.mark.parametrize("case", sorted(ESTIMATE))
def test_estimate_corpus(case, files, tmp_path, capsys):
    change, overrides, message = ESTIMATE[case]
    out = tmp_path / "out"
    args = estimate_args(files, out, **change(files))
    if "--prompt" in args and args[args.index("--prompt") + 1] == "None":
        i = args.index("--prompt")
        args = args[:i] + args[i + 2:]
    for o in overrides:
        args += ["--set", o]
    assert message in run_error(capsys, args)
    assert files_under(out) == []  # nothing written


def _dataset_case(name):
    """(argv, expected text) for the evaluate / synth / train part of the corpus, given (data, models, tmp)."""
    return {
        "evaluate: no such dataset": (lambda D, M, t: ["evaluate", t / "nope", "--out", t / "o"], "no pair list"),
        "evaluate: limit 0": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", t / "o", "--limit", "0"],
                              ">= 1"),
        "evaluate: workers 0": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", t / "o", "--workers", "0"],
                                ">= 1"),
        "evaluate: unknown method": (lambda D, M, t: ["evaluate", D, "--out", t / "o", "--method", "magic"],
                                     "invalid choice"),
        "evaluate: device cuda": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", t / "o", "--set",
                                                   "pipeline.device=cuda:7"], "device"),
        "evaluate: mask_threshold 2": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", t / "o", "--set",
                                                        "pipeline.mask_threshold=2"], "< 1.0"),
        "evaluate: unknown solver": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", t / "o", "--set",
                                                      "pipeline.registration.solver=magic"], "choose one of"),
        "evaluate: out is a file": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", _w(t / "f", "x")],
                                    "is a file"),
        "evaluate: corrupt pair list": (lambda D, M, t: ["evaluate", _copy(D, t, "pairs/train.json", "{"), "--split",
                                                         "train", "--out", t / "o"], "malformed JSON"),
        "evaluate: pair list of numbers": (lambda D, M, t: ["evaluate", _copy(D, t, "pairs/train.json", "[1, 2]"),
                                                            "--split", "train", "--out", t / "o"], "malformed pair list"),
        "evaluate: truncated checkpoint": (lambda D, M, t: ["evaluate", D, "--split", "train", "--out", t / "o",
                                                            "--model", _truncated_checkpoint(t)], "corrupt or truncated"),
        "evaluate: pair list dict": (lambda D, M, t: ["evaluate", _copy(D, t, "pairs/train.json", '{"x": 1}'),
                                                      "--split", "train", "--out", t / "o"], "malformed pair list"),
        "synth: zero pairs": (lambda D, M, t: ["synth", t / "s", "--pairs", "0"], "must be positive"),
        "synth: width 10": (lambda D, M, t: ["synth", t / "s", "--models", M, "--set", "width=10"], ">= 32"),
        "synth: one view per scene": (lambda D, M, t: ["synth", t / "s", "--models", M, "--set", "views_per_scene=1"],
                                      ">= 2"),
        "synth: reversed range": (lambda D, M, t: ["synth", t / "s", "--models", M, "--set", "objects_per_scene=[3,1]"],
                                  "low <= high"),
        "synth: short range": (lambda D, M, t: ["synth", t / "s", "--models", M, "--set", "focal_px=[600]"],
                               "2 values"),
        "synth: boolean as number": (lambda D, M, t: ["synth", t / "s", "--models", M, "--set", "shadows=1"],
                                     "true or false"),
        "synth: fraction 2": (lambda D, M, t: ["synth", t / "s", "--models", M, "--set", "min_visib_fract=2"], "<= 1.0"),
        "synth: no models folder": (lambda D, M, t: ["synth", t / "s", "--models", t / "none"], "not a models folder"),
        "synth: other models folder": (lambda D, M, t: ["synth", D, "--models", _other_models(M, t), *SYNTH_ARGS],
                                       "other models"),
        "synth: unknown split": (lambda D, M, t: ["synth", t / "s", "--split", "banana"], "invalid choice"),
        "synth: out is a file": (lambda D, M, t: ["synth", _w(t / "f", "x"), "--models", M], "is a file"),
        "synth: other seed": (lambda D, M, t: ["synth", D, "--models", M, *SYNTH_ARGS, "--seed", "9"], "other seed"),
        "synth: other settings": (lambda D, M, t: ["synth", D, "--models", M, *SYNTH_ARGS, "--set", "shadows=false"],
                                  "other config"),
        "train: no pair list": (lambda D, M, t: ["train", t / "nope", "--out", t / "o"], "no pair list"),
        "train: zero epochs": (lambda D, M, t: ["train", D, "--out", t / "o", "--epochs", "0"], ">= 1"),
        "train: batch 0": (lambda D, M, t: ["train", D, "--out", t / "o", "--set", "batch_size=0"], ">= 1"),
        "train: negative lr": (lambda D, M, t: ["train", D, "--out", t / "o", "--set", "optim.lr=-1"], "> 0.0"),
        "train: flip probability 1.5": (lambda D, M, t: ["train", D, "--out", t / "o", "--set",
                                                         "augment.hflip_prob=1.5"], "<= 1.0"),
        "train: NaN margin": (lambda D, M, t: ["train", D, "--out", t / "o", "--set", "loss.pos_margin=nan"], "finite"),
        "train: unknown precision": (lambda D, M, t: ["train", D, "--out", t / "o", "--set", "precision=bf17"],
                                     "choose one of"),
        "train: gpu that is not there": (lambda D, M, t: ["train", D, "--out", t / "o", "--set", "accelerator=cuda"]
                                         if not _has_cuda() else ["train", D, "--out", t / "o", "--set", "limit=0"],
                                         "CUDA" if not _has_cuda() else ">= 1"),
        "train: unknown accelerator": (lambda D, M, t: ["train", D, "--out", t / "o", "--set", "accelerator=abacus"],
                                       "choose one of"),
        "train: out is a file": (lambda D, M, t: ["train", D, "--out", _w(t / "f", "x")], "is a file"),
        "train: out under a file": (lambda D, M, t: ["train", D, "--out", _w(t / "f", "x") / "o"], "lies under"),
        "train: resume with other settings": (lambda D, M, t: ["train", D, "--out", _trained_stamp(t), "--set",
                                                               "optim.lr=0.5"], "other settings"),
        "doctor: not a folder": (lambda D, M, t: ["doctor", t / "nothing"], "not a folder"),
    }[name]


DATASET_CASES = ["evaluate: no such dataset", "evaluate: limit 0", "evaluate: workers 0", "evaluate: unknown method",
                 "evaluate: device cuda", "evaluate: mask_threshold 2", "evaluate: unknown solver",
                 "evaluate: out is a file", "evaluate: corrupt pair list", "evaluate: pair list of numbers",
                 "evaluate: pair list dict", "evaluate: truncated checkpoint", "synth: zero pairs", "synth: width 10", "synth: one view per scene",
                 "synth: reversed range", "synth: short range", "synth: boolean as number", "synth: fraction 2",
                 "synth: no models folder", "synth: other models folder", "synth: unknown split",
                 "synth: out is a file", "synth: other seed", "synth: other settings",
                 "train: no pair list", "train: zero epochs", "train: batch 0", "train: negative lr",
                 "train: flip probability 1.5", "train: NaN margin", "train: unknown precision",
                 "train: gpu that is not there", "train: unknown accelerator", "train: out is a file",
                 "train: out under a file", "train: resume with other settings",
                 "doctor: not a folder"]


def _has_cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def _copy(data: Path, tmp: Path, rel: str, content: str) -> Path:
    """A copy of the dataset with one file replaced."""
    dst = tmp / "copy"
    shutil.copytree(data, dst)
    (dst / rel).write_text(content)
    return dst


def _other_models(models: Path, tmp: Path) -> Path:
    """A copy of the models folder with one description changed."""
    dst = tmp / "models2"
    shutil.copytree(models, dst)
    objects = json.loads((dst / "objects.json").read_text())
    next(iter(objects.values()))["description"] = "large green box"
    (dst / "objects.json").write_text(json.dumps(objects))
    return dst


def _trained_stamp(tmp: Path) -> Path:
    """An output folder whose training was started with the default settings."""
    out = tmp / "trained"
    out.mkdir()
    from oryon.training.train import TrainConfig, _RUN_ONLY
    from dataclasses import asdict

    cfg = {k: v for k, v in asdict(TrainConfig()).items() if k not in _RUN_ONLY}
    (out / "train_settings.json").write_text(json.dumps({"config": cfg, "split": "train", "pairs_sha256": "x"}))
    return out


@pytest.mark.parametrize("case", DATASET_CASES)
def test_job_corpus(case, dataset, tmp_path, capsys):
    data, models = dataset
    before = files_under(data)
    build, message = _dataset_case(case)
    argv = build(data, models, tmp_path)
    assert message in run_error(capsys, argv)
    assert files_under(data) == before  # the dataset is untouched
    out = tmp_path / "o"
    assert not (out / "summary.json").exists() and not (out / "config.json").exists()
    assert not list(out.glob("*.safetensors")) and not (out / "train_settings.json").exists()


def test_corpus_size():
    assert len(ESTIMATE) + len(DATASET_CASES) >= 60


@pytest.mark.parametrize("argv, message", [
    (["estimate", "--prompt", "x"], "required"),
    (["doctor", "/nonexistent/x"], "not a folder"),
])
def test_real_process_one_line_no_traceback(argv, message):
    proc = subprocess.run([sys.executable, "-m", "oryon.cli", *argv], capture_output=True, text=True,
                          env={"PYTHONPATH": SRC, "PATH": "/usr/bin:/bin"}, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr


# ----------------------------------------------------------------------------- warnings and hints


def test_depth_in_the_wrong_unit_gets_a_warning_naming_the_scale(files, tmp_path, capsys):
    from oryon.data.view import load_view

    with pytest.warns(oryon.errors.OryonWarning, match=r"likely scale is 0.1 \(--anchor-depth-scale 0.1\)"):
        load_view(files / "anchor_rgb.png", files / "anchor_depth.png", files / "anchor_camera.json", 1.0, "anchor")
    with pytest.warns(oryon.errors.OryonWarning, match=r"\(29.9 m\) is implausible .* likely scale is 0.32"):
        load_view(files / "anchor_rgb.png", files / "anchor_depth.png", files / "anchor_camera.json", 3.2, "anchor")
    with pytest.warns(oryon.errors.OryonWarning, match=r"median depth 3.271 mm .* likely scale is 0.035"):
        load_view(files / "anchor_rgb.png", files / "anchor_depth.png", files / "anchor_camera.json", 0.00035, "anchor")


def test_intrinsics_for_another_image_size_get_a_warning(files):
    from oryon.data.view import load_view

    (files / "k.json").write_text(json.dumps({"cam_K": [1200, 0, 640, 0, 1200, 480, 0, 0, 1], "depth_scale": 0.1}))
    with pytest.warns(oryon.errors.OryonWarning, match="another resolution"):
        load_view(files / "query_rgb.png", files / "query_depth.png", files / "k.json", name="query")


def test_failure_reason_names_a_depth_in_the_wrong_unit(files, tmp_path, capsys):
    out = tmp_path / "out"
    # both depths 10x too far keep the shape, so registration may still succeed: more inliers are asked
    # for than matches can exist (max_matches 500), so the pose is refused and the reason is explained
    code = main(estimate_args(files, out, **{"--anchor-depth-scale": 1, "--query-depth-scale": 1})
                + ["--set", "min_inliers=1000"])
    err = capsys.readouterr().err
    assert "warning: anchor: median depth" in err and "Traceback" not in err
    reason = json.loads((out / "pose.json").read_text())["reason"]
    assert code == 3 and "is the depth in another unit (x0.1" in reason


def test_doctor_lists_every_problem(dataset, tmp_path, capsys):
    data, _ = dataset
    assert main(["doctor", str(data)]) == 0
    bad = tmp_path / "bad"
    shutil.copytree(data, bad)
    (bad / "train" / "000001" / "scene_gt.json").unlink()
    (bad / "train" / "000000" / "depth" / "000000.png").write_bytes(b"broken")
    capsys.readouterr()
    assert main(["doctor", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "cannot read depth image" in out and "no scene_gt.json" in out and "scene(s) [1] missing" in out
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    for side in ("anchor", "query"):
        for kind in ("rgb.png", "depth.png", "camera.json"):
            shutil.copy(example_dir() / f"{side}_{kind}", inputs / f"{side}_{kind}")
    _png(inputs / "query_depth.png", np.full((480, 640), 9, np.uint8))
    _w(inputs / "anchor_camera.json", {"fx": True, "fy": 1, "cx": 2, "cy": 3})
    assert main(["doctor", str(inputs)]) == 1
    out = capsys.readouterr().out
    assert "8-bit" in out and "must be numbers" in out and "2 problem(s)" in out


def test_preview_of_a_dataset_with_images_of_different_sizes(dataset, tmp_path):
    data, _ = dataset
    mixed = tmp_path / "mixed"
    shutil.copytree(data, mixed)
    for folder in ("rgb", "mask_visib"):  # scene 1 from a camera with half the resolution
        for f in (mixed / "train" / "000001" / folder).iterdir():
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(f), cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_NEAREST))
    assert main(["preview", str(mixed), "--split", "train", "--out", str(tmp_path / "p.png")]) == 0
    assert cv2.imread(str(tmp_path / "p.png")) is not None


def test_unwritable_out_is_refused_before_the_pipeline(files, tmp_path, capsys, monkeypatch):
    import oryon.io

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(oryon.io.tempfile, "mkstemp", refuse)  # as root, chmod cannot make a folder read-only
    monkeypatch.setattr("oryon.pipeline.OryonPipeline.from_pretrained",
                        lambda *a, **k: pytest.fail("the pipeline must not be built"))
    assert "is not writable: Permission denied" in run_error(capsys, estimate_args(files, tmp_path / "out"))


def test_synth_restart_renders_a_split_made_with_other_arguments_again(dataset, tmp_path, capsys):
    data, models = dataset
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    argv = ["synth", str(copy), "--models", str(models), *SYNTH_ARGS, "--seed", "9"]
    assert main(argv) == 2 and "other seed" in capsys.readouterr().err
    assert main(argv + ["--restart"]) == 0
    assert json.loads((copy / "synth-train.json").read_text())["seed"] == 9
    assert main(argv) == 0  # now it resumes
    from oryon.data.pairs import load_pairs

    assert len(load_pairs(copy / "pairs" / "train.json")) == 4
