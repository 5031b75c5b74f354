"""Kill tests: synth, evaluate and train stopped by SIGKILL or SIGINT (Ctrl-C) in the middle, then run
again with the same command, end where an uninterrupted run ends."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import torch
import pytest

import oryon
from oryon.cli import main
from tiny_data import SYNTH_ARGS, make_dataset, make_models

SRC = str(Path(oryon.__file__).resolve().parents[1])
SIGNALS = [signal.SIGKILL, signal.SIGINT]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    models = make_models(root)
    return make_dataset(root, models), models


def interrupt_when(argv, ready, sig, timeout=240) -> int:
    """Run `oryon ARGV` in a real process, send `sig` as soon as `ready()` holds; its exit code
    (None when it finished before it could be interrupted)."""
    env = {**os.environ, "PYTHONPATH": SRC}
    # a shell's background jobs ignore SIGINT and children inherit that: restore Ctrl-C as a user has it
    proc = subprocess.Popen([sys.executable, "-m", "oryon.cli", *map(str, argv)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    end = time.monotonic() + timeout
    while not ready() and proc.poll() is None and time.monotonic() < end:
        time.sleep(0.02)
    if proc.poll() is not None:
        return None
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    if sig == signal.SIGINT:
        assert "Traceback" not in err and "interrupted" in err, err
    return proc.returncode


def expected_code(sig):
    return 130 if sig == signal.SIGINT else -signal.SIGKILL


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_synth_resumes_to_the_same_dataset(sig, dataset, tmp_path):
    reference, models = dataset
    out = tmp_path / "data"
    argv = ["synth", out, "--models", models, *SYNTH_ARGS]
    code = interrupt_when(argv, lambda: (out / "train" / "000000" / "scene_gt.json").is_file(), sig)
    assert code == expected_code(sig)
    assert not (out / "pairs" / "train.json").exists()  # stopped before the end
    assert main([str(a) for a in argv]) == 0
    assert (out / "pairs" / "train.json").read_text() == (reference / "pairs" / "train.json").read_text()
    scenes = sorted(p.name for p in (reference / "train").iterdir())
    assert sorted(p.name for p in (out / "train").iterdir()) == scenes
    for s in scenes:
        for name in ("scene_gt.json", "scene_camera.json"):
            assert (out / "train" / s / name).read_text() == (reference / "train" / s / name).read_text()
        a = cv2.imread(str(out / "train" / s / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(reference / "train" / s / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert (a == b).all()


def _scores(out: Path) -> list[dict]:
    rows = [json.loads(p.read_text()) for p in sorted((out / "pairs").glob("*.json"))]
    return [{k: v for k, v in r.items() if k != "timings"} for r in rows]


@pytest.fixture(scope="module")
def evaluated(dataset, tmp_path_factory):
    data, _ = dataset
    out = tmp_path_factory.mktemp("eval-ref")
    assert main(["evaluate", str(data), "--split", "train", "--method", "gt-corr", "--prior", "oracle",
                 "--workers", "1", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_evaluate_resumes_to_the_same_scores(sig, dataset, evaluated, tmp_path):
    data, _ = dataset
    out = tmp_path / "ev"
    argv = ["evaluate", data, "--split", "train", "--method", "gt-corr", "--prior", "oracle", "--workers", "1",
            "--out", out]
    code = interrupt_when(argv, lambda: any((out / "pairs").glob("0*.json")), sig)
    assert code == expected_code(sig)
    assert not (out / "summary.json").exists()
    assert main([str(a) for a in argv]) == 0
    assert _scores(out) == _scores(evaluated)
    ref, got = (json.loads((d / "summary.json").read_text()) for d in (evaluated, out))
    assert {k: got[k] for k in ("AR", "n_pairs", "n_failed")} == {k: ref[k] for k in ("AR", "n_pairs", "n_failed")}


def test_evaluate_recomputes_a_damaged_pair_and_keeps_a_fuller_summary(dataset, evaluated, tmp_path, capsys):
    import shutil

    data, _ = dataset
    out = tmp_path / "ev"
    shutil.copytree(evaluated, out)
    first = sorted((out / "pairs").glob("*.json"))[0]
    first.write_text('{"pair_id": ')
    argv = ["evaluate", str(data), "--split", "train", "--method", "gt-corr", "--prior", "oracle", "--workers", "1",
            "--out", str(out)]
    capsys.readouterr()
    assert main(argv) == 0
    assert "is damaged: computing this pair again" in capsys.readouterr().err
    assert _scores(out) == _scores(evaluated)
    full = (out / "summary.json").read_text()
    assert main(argv + ["--limit", "1"]) == 0
    assert "kept" in capsys.readouterr().err and (out / "summary.json").read_text() == full
    pairs = data / "pairs" / "train.json"
    other = tmp_path / "other"  # same dataset, another pair list: refused
    shutil.copytree(data, other)
    rows = json.loads(pairs.read_text())
    (other / "pairs" / "train.json").write_text(json.dumps(rows["pairs"][:2] if isinstance(rows, dict) else rows[:2]))
    assert main(argv[:1] + [str(other)] + argv[2:]) == 2
    assert "pairs_sha256" in capsys.readouterr().err


TRAIN = ["--epochs", "2", "--set", "batch_size=1", "--set", "num_matches=16"]


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    data, _ = dataset
    out = tmp_path_factory.mktemp("train-ref")
    cache = tmp_path_factory.mktemp("feature-cache")  # shared: the encoders' outputs are computed once
    assert main(["train", str(data), "--out", str(out), *TRAIN, "--set", f"cache_dir={cache}"]) == 0
    return json.loads((out / "train_log.json").read_text()), cache


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_train_resumes_from_the_saved_step(sig, dataset, trained, tmp_path):
    data, _ = dataset
    trained, cache = trained
    out = tmp_path / "tr"
    argv = ["train", data, "--out", out, *TRAIN, "--set", f"cache_dir={cache}"]
    # checkpoint at every step, so that even SIGKILL finds a recent one
    code = interrupt_when(argv + ["--set", "checkpoint_seconds=0.001"], lambda: (out / "last.ckpt").is_file(), sig)
    assert code == expected_code(sig)
    assert (out / "last.ckpt").is_file() and not (out / "train_log.json").exists()
    assert main([str(a) for a in argv]) == 0
    log = json.loads((out / "train_log.json").read_text())
    assert log["steps"] == trained["steps"] and log["epochs"] == trained["epochs"]
    assert 0 < log["resumed_from_step"] < trained["steps"]  # continued from the saved step
    assert log["trained_with"] == trained["trained_with"]
    # and with the optimiser's state: Adam counted every step, not only those after the resume
    adam = torch.load(out / "last.ckpt", map_location="cpu", weights_only=True)["optimizer_states"][0]["state"]
    assert adam and {int(v["step"]) for v in adam.values()} == {trained["steps"]}


def test_train_fine_tunes_from_a_checkpoint(dataset, trained, tmp_path):
    # init_checkpoint starts fusion + decoder from a trained file (almost no learning rate: stays there)
    from safetensors.torch import load_file

    data, _ = dataset
    _, cache = trained
    still = ["--epochs", "1", "--set", "batch_size=1", "--set", "num_matches=16", "--set", f"cache_dir={cache}",
             "--set", "optim.lr=1e-12", "--set", "optim.min_lr=0"]
    start = tmp_path / "start"
    assert main(["train", str(data), "--out", str(start), *still]) == 0
    tuned, fresh = tmp_path / "tuned", tmp_path / "fresh"
    assert main(["train", str(data), "--out", str(tuned), *still, "--set", "seed=1",
                 "--set", f"init_checkpoint={start / 'oryon-lite.safetensors'}"]) == 0
    assert main(["train", str(data), "--out", str(fresh), *still, "--set", "seed=1"]) == 0
    ref, got, other = (load_file(str(d / "oryon-lite.safetensors")) for d in (start, tuned, fresh))
    assert all(torch.allclose(ref[k], got[k], atol=1e-6) for k in ref)
    assert not all(torch.allclose(ref[k], other[k], atol=1e-6) for k in ref)  # seed 1 alone starts elsewhere
