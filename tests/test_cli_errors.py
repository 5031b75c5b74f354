"""Bad input gets one clear line on stderr and exit code 2 (never a traceback or a silent pose)."""
import json
import shutil

import cv2
import numpy as np
import pytest

from oryon.cli import main
from oryon.demo import example_dir


@pytest.fixture()
def files(tmp_path):
    """A copy of the bundled example pair that each test may break."""
    for f in example_dir().iterdir():
        shutil.copy(f, tmp_path / f.name)
    return tmp_path


def estimate_args(d, **changes):
    args = {
        "--anchor-rgb": d / "anchor_rgb.png", "--anchor-depth": d / "anchor_depth.png",
        "--anchor-intrinsics": d / "anchor_camera.json",
        "--query-rgb": d / "query_rgb.png", "--query-depth": d / "query_depth.png",
        "--query-intrinsics": d / "query_camera.json",
        "--prompt": "a mug", "--out": d / "out",
    }
    args.update(changes)
    flat = ["estimate"]
    for k, v in args.items():
        flat += [k, str(v)]
    return flat


def run_error(capsys, argv):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and ": error: " in lines[0] and "Traceback" not in err, err
    return lines[0]


def write(path, text):
    path.write_text(text)
    return path


CASES = {
    "missing rgb": (lambda d: {"--anchor-rgb": d / "nope.png"}, "RGB image not found"),
    "missing depth": (lambda d: {"--query-depth": d / "nope.png"}, "depth image not found"),
    "missing intrinsics": (lambda d: {"--anchor-intrinsics": d / "nope.json"}, "intrinsics file not found"),
    "empty intrinsics": (lambda d: {"--anchor-intrinsics": write(d / "k.json", "")}, "empty"),
    "garbage intrinsics": (lambda d: {"--anchor-intrinsics": write(d / "k.json", "fx=600 please")},
                           "neither JSON nor"),
    "8 numbers": (lambda d: {"--anchor-intrinsics": write(d / "k.json", json.dumps(list(range(1, 9))))},
                  "9 values"),
    "negative focal": (lambda d: {"--query-intrinsics": write(d / "k.json", json.dumps(
        {"fx": -600, "fy": 600, "cx": 320, "cy": 240}))}, "positive"),
    "fx not a number": (lambda d: {"--query-intrinsics": write(d / "k.json", json.dumps(
        {"fx": "wide", "fy": 600, "cx": 320, "cy": 240}))}, "must be numbers"),
    "unknown intrinsics keys": (lambda d: {"--query-intrinsics": write(d / "k.json", json.dumps({"focal": 600}))},
                                "none of fx/fy/cx/cy"),
    "not upper triangular": (lambda d: {"--query-intrinsics": write(d / "k.json", json.dumps(
        [[600, 0, 320], [5, 600, 240], [0, 0, 1]]))}, "form"),
    "whole scene_camera.json": (lambda d: {"--query-intrinsics": write(d / "k.json", json.dumps(
        {"0": {"cam_K": [600, 0, 320, 0, 600, 240, 0, 0, 1]}, "1": {"cam_K": [600, 0, 320, 0, 600, 240, 0, 0, 1]}}))},
        "scene_camera.json with 2 images"),
    "depth scale not a number": (lambda d: {"--anchor-intrinsics": write(d / "k.json", json.dumps(
        {"cam_K": [600, 0, 320, 0, 600, 240, 0, 0, 1], "depth_scale": "x"}))}, "depth_scale must be a number"),
    "binary intrinsics": (lambda d: {"--anchor-intrinsics": d / "anchor_depth.png"}, "not text"),
    "skew": (lambda d: {"--anchor-intrinsics": write(d / "k.json", json.dumps(
        [[600, 3, 320], [0, 600, 240], [0, 0, 1]]))}, "skew"),
    "empty prompt": (lambda d: {"--prompt": "   "}, "prompt is empty"),
    "negative depth scale": (lambda d: {"--anchor-depth-scale": -1}, "depth scale must be positive"),
    "unknown model": (lambda d: {"--model": d / "missing.safetensors"}, "neither a preset"),
    "mesh without pose": (lambda d: {"--model-mesh": d / "m.ply"}, "go together"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_estimate_rejects(case, files, capsys):
    change, message = CASES[case]
    line = run_error(capsys, estimate_args(files, **change(files)))
    assert message in line


def test_mismatched_image_sizes(files, capsys):
    depth = cv2.imread(str(files / "anchor_depth.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(files / "anchor_depth.png"), depth[:200])
    assert "does not match RGB size" in run_error(capsys, estimate_args(files))


def test_empty_depth(files, capsys):
    cv2.imwrite(str(files / "query_depth.png"), np.zeros((480, 640), np.uint16))
    assert "depth is empty" in run_error(capsys, estimate_args(files))


def test_colour_image_as_depth(files, capsys):
    shutil.copy(files / "query_rgb.png", files / "query_depth.png")
    assert "single-channel" in run_error(capsys, estimate_args(files))


def test_corrupt_rgb(files, capsys):
    (files / "anchor_rgb.png").write_bytes(b"\x89PNG not really")
    assert "cannot read image" in run_error(capsys, estimate_args(files))


@pytest.mark.parametrize("override, message", [
    ("registration.solver=magic", "choose one of spectral, ransac"),
    ("matching.max_matches=many", "bad value"),
    ("matching.nope=1", "unknown config key"),
    ("no_equals_sign", "key=value"),
    ("registration={}", "is a section"),
])
def test_bad_overrides(override, message, files, capsys):
    assert message in run_error(capsys, estimate_args(files) + ["--set", override])


def test_evaluate_and_synth_inputs(tmp_path, capsys):
    assert "no pair list" in run_error(capsys, ["evaluate", tmp_path, "--out", tmp_path / "o"])
    (tmp_path / "models").mkdir()
    assert "number of pairs must be positive" in run_error(capsys, ["synth", tmp_path / "d", "--pairs", "0"])
    assert "missing file" in run_error(capsys, ["table", tmp_path])
