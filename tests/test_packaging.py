"""`pip install .` into a fresh virtual environment (no access to the development venv's packages),
then the commands a user runs: `add-object`, `synth` (the [synth] extra), `evaluate`, and the one-line
answer of a command whose extra is missing (`train`).

Slow (a full torch install: about 7 minutes on a loaded 2-core machine): marked `slow`, run in CI.
Packages come from the machine's configured package indexes, as for any user.
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_MAKE_MESH = """
import trimesh
m = trimesh.creation.box((0.08, 0.05, 0.12))  # metres
m.visual.vertex_colors = [200, 30, 30, 255]
m.export("box.ply")
"""
_SYNTH_WITHOUT_FAISS = """
import sys
from oryon.cli import main
rc = main(["synth", "bench", "--split", "test", "--pairs", "2", "--models", "models", "--set", "width=320",
           "--set", "height=240", "--set", "objects_per_scene=[1,1]"])
assert rc == 0, rc
assert "faiss" not in sys.modules and "lightning" not in sys.modules, "synth loaded matching / training"
"""


def _run(cmd, cwd, env, timeout=1800):
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return out.returncode, out.stdout, out.stderr


@pytest.mark.slow
def test_fresh_venv_pip_install_then_synth_and_evaluate():
    with tempfile.TemporaryDirectory(prefix="oryon-fresh-") as tmp:  # ~6 GB: removed at the end
        tmp = Path(tmp)
        src = tmp / "src-copy"  # pip builds in the source tree: build from a copy, not the checkout
        shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "*.egg-info", "build", "__pycache__",
                                                                 ".pytest_cache", "tests"))
        venv = tmp / "venv"
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        py, pip, oryon = venv / "bin" / "python", [str(venv / "bin" / "python"), "-m", "pip"], str(venv / "bin" / "oryon")
        rc, _, err = _run(pip + ["install", "-q", "-c", str(src / "constraints.txt"), f"{src}[synth]"], tmp, env)
        assert rc == 0, err[-3000:]
        rc, _, err = _run(pip + ["install", "-q", "--no-deps", "pyrender==0.1.45"], tmp, env)
        assert rc == 0, err[-3000:]

        work = tmp / "work"
        work.mkdir()
        rc, out, err = _run([str(py), "-c", "import sys, oryon; print(oryon.__file__); assert 'torch' not in sys.modules"],
                            work, env)
        assert rc == 0 and str(venv) in out, (out, err[-2000:])
        assert _run([str(py), "-c", _MAKE_MESH], work, env)[0] == 0
        rc, _, err = _run([oryon, "add-object", "box.ply", "--models", "models", "--name", "Red box",
                           "--description", "small red box", "--scale-to-mm", "1000"], work, env)
        assert rc == 0, err[-2000:]
        rc, _, err = _run([str(py), "-c", _SYNTH_WITHOUT_FAISS], work, env)
        assert rc == 0, err[-3000:]
        rc, out, err = _run([oryon, "evaluate", "bench", "--method", "oryon", "--out", "ev", "--workers", "1"], work, env)
        assert rc == 0, err[-3000:]
        summary = json.loads((work / "ev" / "summary.json").read_text())
        assert summary["n_pairs"] == 2 and 0 <= summary["AR"] <= 100 and summary["mIoU"] > 0
        rc, _, err = _run([oryon, "train", "bench", "--out", "tr"], work, env)
        assert rc == 2 and err.strip().endswith("pip install 'oryon[train]'"), err[-2000:]
