"""Bounded-time, seeded fuzzing of the image, depth and intrinsics loaders: whatever the bytes or the
JSON shape, the answer is a value or an OryonInputError, never another exception."""
import json
import time

import cv2
import numpy as np

from oryon.data.bop import read_depth, read_rgb
from oryon.data.view import load_intrinsics, load_view, parse_intrinsics
from oryon.errors import OryonInputError

SECONDS = 1.5  # per loader family


def _random_json(rng, depth=0):
    kind = rng.integers(0, 9 if depth < 4 else 5)
    if kind == 0:
        return None
    if kind == 1:
        return bool(rng.integers(2))
    if kind == 2:
        return float(rng.choice([0.0, -1.0, 1e300, -1e-300, 600.0, np.nan, np.inf, 320.5]))
    if kind == 3:
        return int(rng.integers(-10 ** 6, 10 ** 6))
    if kind == 4:
        return ["", "600", "fx", "NaN", "\u00e9"][int(rng.integers(5))]
    keys = ["fx", "fy", "cx", "cy", "K", "cam_K", "depth_scale", "camera_matrix", "intrinsics", "0", "x"]
    if kind in (5, 6):
        return [_random_json(rng, depth + 1) for _ in range(int(rng.choice([0, 1, 3, 9, 9, 12])))]
    return {keys[int(rng.integers(len(keys)))]: _random_json(rng, depth + 1) for _ in range(int(rng.integers(0, 6)))}


def _numbers_shaped(rng):
    """Mostly valid-looking intrinsics with one thing off."""
    K = [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]
    i = int(rng.integers(9))
    K[i] = _random_json(rng, 4)
    shapes = [K, {"cam_K": K, "depth_scale": _random_json(rng, 4)}, dict(zip(("fx", "fy", "cx", "cy"), K[:4]))]
    return shapes[int(rng.integers(len(shapes)))]


def _until(seconds, step):
    end, n = time.perf_counter() + seconds, 0
    while time.perf_counter() < end:
        step(n)
        n += 1
    return n


def _only_input_errors(call):
    try:
        call()
    except OryonInputError:
        pass


def test_intrinsics_json_shapes(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "k.json"

    def step(n):
        obj = _random_json(rng) if n % 2 else _numbers_shaped(rng)
        _only_input_errors(lambda: parse_intrinsics(obj))
        path.write_text(json.dumps(obj, allow_nan=True))
        _only_input_errors(lambda: load_intrinsics(path))
    assert _until(SECONDS, step) > 50


def test_random_bytes_to_every_loader(tmp_path):
    rng = np.random.default_rng(1)
    ok, png = cv2.imencode(".png", np.full((40, 40), 5000, np.uint16))
    seeds = [png.tobytes(), cv2.imencode(".png", np.zeros((40, 40, 3), np.uint8))[1].tobytes(), b"[600, 0, 320]"]
    good_rgb, good_depth = tmp_path / "rgb.png", tmp_path / "depth.png"
    cv2.imwrite(str(good_rgb), np.zeros((40, 40, 3), np.uint8))
    cv2.imwrite(str(good_depth), np.full((40, 40), 5000, np.uint16))
    (tmp_path / "k.json").write_text(json.dumps({"fx": 40, "fy": 40, "cx": 20, "cy": 20}))
    path = tmp_path / "fuzz.png"

    def step(n):
        if n % 3 == 0:  # pure noise
            data = rng.bytes(int(rng.integers(0, 2048)))
        else:  # a valid file with some bytes flipped or cut
            data = bytearray(seeds[n % len(seeds)])
            for _ in range(int(rng.integers(1, 6))):
                data[int(rng.integers(len(data)))] = int(rng.integers(256))
            data = bytes(data[: int(rng.integers(1, len(data) + 1))])
        path.write_bytes(data)
        _only_input_errors(lambda: read_rgb(path))
        _only_input_errors(lambda: read_depth(path, 1.0))
        _only_input_errors(lambda: load_intrinsics(path))
        _only_input_errors(lambda: load_view(path, good_depth, tmp_path / "k.json"))
        _only_input_errors(lambda: load_view(good_rgb, path, tmp_path / "k.json"))
    assert _until(SECONDS, step) > 20


def test_damaged_checkpoints(tmp_path):
    """Cut or bit-flipped checkpoints and random config metadata: an OryonInputError or a model."""
    import torch
    from safetensors.torch import save_file

    from oryon.model import load_checkpoint
    from oryon.model.pretrained import pretrained_path

    rng = np.random.default_rng(2)
    shipped = pretrained_path("oryon-lite").read_bytes()
    path = tmp_path / "c.safetensors"

    def step(n):
        if n % 2:
            data = bytearray(shipped[: 1 << 16])  # the header and the first tensors
            for _ in range(int(rng.integers(1, 4))):
                data[int(rng.integers(min(len(data), 4096)))] = int(rng.integers(256))
            path.write_bytes(bytes(data[: int(rng.integers(0, len(data) + 1))]))
        else:
            meta = json.dumps(_random_json(rng), allow_nan=True)
            save_file({"fusion.x": torch.zeros(1)}, str(path), metadata={"oryon_config": meta})
        _only_input_errors(lambda: load_checkpoint(path, load_encoders=False))
    assert _until(SECONDS, step) > 10
