"""The public API: lazy exports, no process-wide side effects, configs not mutated, device=,
internal failures kept apart from bad input."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = str(Path(__file__).resolve().parents[1] / "src")

_SIDE_EFFECTS = r"""
import json, os, sys
import numpy as np
env, printopts = dict(os.environ), np.get_printoptions()
import oryon
report = {"torch_after_import": "torch" in sys.modules, "import_changed_env": dict(os.environ) != env}
from oryon import OryonPipeline, PipelineConfig, View, load_view
from oryon.demo import load_example
from oryon.data import rendering
pipe = OryonPipeline.from_pretrained("lite")
anchor, query, info = load_example()
result = pipe(anchor, query, info["prompt"])
renderer = rendering.Renderer()
# opencv's own import prepends its library folder to LD_LIBRARY_PATH (for subprocesses), and Open3D's
# (geometric descriptors) sets TCM_ENABLE=1, read lazily by its OpenMP runtime; not ours to undo
changed = sorted(k for k in set(env) | set(os.environ)
                 if env.get(k) != os.environ.get(k) and k not in ("LD_LIBRARY_PATH", "TCM_ENABLE"))
report.update(ok=result.ok, env_changed=changed,
              printopts_same=np.get_printoptions() == printopts, infty_patched=hasattr(np, "infty"))
print(json.dumps(report))
"""


def test_import_and_pipeline_leave_the_process_alone():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "HF_", "PYOPENGL", "TRANSFORMERS"))}
    env["PYTHONPATH"] = SRC
    out = subprocess.run([sys.executable, "-c", _SIDE_EFFECTS], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report == {"torch_after_import": False, "import_changed_env": False, "ok": True, "env_changed": [], "printopts_same": True,
                      "infty_patched": hasattr(__import__("numpy"), "infty")}


def test_public_names():
    import oryon
    from oryon.config import PipelineConfig
    from oryon.data.view import View, load_view
    from oryon.pipeline import OryonPipeline

    assert (oryon.OryonPipeline, oryon.View, oryon.load_view, oryon.PipelineConfig) == (
        OryonPipeline, View, load_view, PipelineConfig)
    assert {"OryonPipeline", "View", "load_view", "PipelineConfig"} <= set(oryon.__all__) <= set(dir(oryon))
    with pytest.raises(AttributeError):
        oryon.no_such_name


def test_from_pretrained_copies_the_config_and_takes_a_device():
    from oryon import OryonPipeline, PipelineConfig

    cfg = PipelineConfig(mask_threshold=0.4)
    pipe = OryonPipeline.from_pretrained("lite", cfg=cfg, overrides=["matching.max_matches=123"], device="cpu")
    assert cfg == PipelineConfig(mask_threshold=0.4)  # untouched
    assert pipe.cfg is not cfg and pipe.cfg.matching.max_matches == 123 and pipe.cfg.mask_threshold == 0.4
    assert pipe.device.type == "cpu" and next(pipe.model.parameters()).device.type == "cpu"


def test_profiles_are_overrides_that_set_can_still_change():
    from oryon import OryonPipeline
    from oryon.config import PROFILES, PipelineConfig, apply_overrides, profile_overrides
    from oryon.errors import OryonInputError

    paper = apply_overrides(PipelineConfig(), profile_overrides("paper"))
    assert (paper.mask_refine, paper.depth_smoothing_mm, paper.matching.descriptor) == ("none", 0.0, "visual")
    assert (paper.registration.solver, paper.registration.verify, paper.registration.icp) == ("spectral", False, False)
    assert apply_overrides(PipelineConfig(), profile_overrides("default")) == PipelineConfig()
    assert profile_overrides("fast", "pipeline.") == [f"pipeline.{o}" for o in PROFILES["fast"]]
    with pytest.raises(OryonInputError, match="unknown profile 'quick'; known: default, fast, paper"):
        profile_overrides("quick")
    pipe = OryonPipeline.from_pretrained("lite", profile="fast", overrides=["mask_threshold=0.4"])
    assert pipe.cfg.mask_refine == "depth" and pipe.cfg.mask_threshold == 0.4
    assert OryonPipeline.from_pretrained("lite", profile="fast", overrides=["mask_refine=joint"]).cfg.mask_refine == "joint"


def test_cli_keeps_internal_errors_apart_from_bad_input(monkeypatch):
    """A broken invariant is a bug: it must not be reported as "bad input" with exit code 2."""
    from oryon import cli
    from oryon.errors import OryonInputError, OryonInternalError

    def broken(a):
        raise OryonInternalError("invariant broken")

    def bad_input(a):
        raise OryonInputError("bad thing")

    parser = cli.build_parser()
    args = parser.parse_args(["table", "x"])
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    monkeypatch.setattr(args, "func", broken, raising=False)
    monkeypatch.setattr(parser, "parse_args", lambda argv=None: args)
    assert issubclass(OryonInternalError, RuntimeError) and not issubclass(OryonInternalError, OryonInputError)
    with pytest.raises(OryonInternalError):
        cli.main(["table", "x"])
    args.func = bad_input
    assert cli.main(["table", "x"]) == 2


def test_paper_preset_refuses_to_run_on_catseg_weights_alone(tmp_path):
    """README: without trained heads the paper preset refuses to run (CAT-Seg leaves some untrained)."""
    from oryon import OryonPipeline
    from oryon.errors import OryonInputError

    with pytest.raises(OryonInputError, match="checkpoint=FILE"):
        OryonPipeline.from_pretrained("paper", overrides=[f"catseg_weights={tmp_path / 'catseg.pth'}"])
