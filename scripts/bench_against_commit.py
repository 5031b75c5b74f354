"""Time per pair of this checkout's pipeline settings against the lite pipeline of an earlier commit.

Issue 8 bounds the time per pair relative to the pipeline as it stood when the issue was filed (commit
35f26ea, the lite preset with the paper's matching and fp32 encoders). `bench_pipeline_cost.py` times a
stand-in for it in this checkout ("paper setting, fp32"), which shares this checkout's speed-ups; this
script times the earlier commit's own code instead. Each setting runs in its own process on the same
pairs, and the processes take turns for `--rounds` rounds, so a busy machine slows all alike; the first
pair of every run warms up and is not counted.

With `--evaluate` each run is instead a whole `oryon evaluate DATA --prior predicted` (its defaults: every
pair, two worker processes), timed as the issue says: the pipeline's stages of `seconds_per_stage` in its
summary.json (data loading and metrics left out).

    git worktree add --detach /tmp/oryon-35f26ea 35f26ea
    .venv/bin/python scripts/bench_against_commit.py data/bench0 /tmp/oryon-35f26ea --pairs 20 \\
        --setting default= --setting "fast profile=mask_refine=depth"
    .venv/bin/python scripts/bench_against_commit.py data/bench0 /tmp/oryon-35f26ea --evaluate \\
        --setting default= --setting "fast profile=mask_refine=depth"
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1] / "src"


def time_pairs(data: str, pairs: int, overrides: list[str]) -> dict:
    """Mean wall seconds per pair of the lite pipeline (with `overrides`) over pairs 1..pairs-1 of the
    test split of `data`, and the code timed; only API that the earlier commit has too."""
    import numpy as np

    import oryon
    from oryon.data.bop import BopDataset
    from oryon.data.pairs import load_pairs
    from oryon.pipeline import OryonPipeline

    ds = BopDataset(data, "test")
    chosen = load_pairs(Path(data) / "pairs" / "test.json")[:pairs]
    pipe = OryonPipeline.from_pretrained("lite", overrides=overrides)
    seconds = []
    for p in chosen:
        anchor, query = ds.view(p.scene_a, p.im_a), ds.view(p.scene_q, p.im_q)
        t0 = time.perf_counter()
        pipe(anchor, query, p.prompt)
        seconds.append(time.perf_counter() - t0)
    return {"seconds_per_pair": float(np.mean(seconds[1:])), "code": str(Path(oryon.__file__).parent)}


def _run(name: str, src: Path, overrides: list[str], args: list[str]) -> str:
    """stdout of `args` run on the oryon in `src`; a failure ends the script with its last line."""
    env = dict(os.environ, PYTHONPATH=str(src), OMP_WAIT_POLICY=os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
    out = subprocess.run(args, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or [f"exit code {out.returncode}"])[-1]
        sys.exit(f"bench_against_commit: {name!r} ({' '.join(overrides) or 'defaults'}, code {src}) failed: {last}")
    return out.stdout


def evaluate_setting(name: str, src: Path, data: str, pairs: int | None, overrides: list[str]) -> float:
    """Seconds per pair of the pipeline's stages in the summary.json of a fresh `oryon evaluate` run."""
    with tempfile.TemporaryDirectory() as tmp:
        sets = [arg for o in overrides for arg in ("--set", f"pipeline.{o}")]
        sets += ["--limit", str(pairs)] if pairs else []
        code = "import sys, oryon.cli; print(oryon.cli.__file__, flush=True); sys.exit(oryon.cli.main())"
        stdout = _run(name, src, overrides, [sys.executable, "-c", code, "evaluate", data, "--prior", "predicted",
                                             "--out", tmp, *sets])
        _check_code(name, src, Path(stdout.splitlines()[0]).parent)
        stages = json.loads((Path(tmp) / "summary.json").read_text())["seconds_per_stage"]
    return sum(v for k, v in stages.items() if k not in ("load", "metrics"))


def _check_code(name: str, src: Path, code: Path) -> None:
    if code.resolve() != (src / "oryon").resolve():  # an installed oryon shadowed PYTHONPATH
        sys.exit(f"bench_against_commit: {name!r} ran the code in {code}, not {src / 'oryon'}")


def run_setting(name: str, src: Path, data: str, pairs: int, overrides: list[str]) -> float:
    args = [sys.executable, __file__, "--worker", data, "--pairs", str(pairs), "--overrides", json.dumps(overrides)]
    result = json.loads(_run(name, src, overrides, args).strip().splitlines()[-1])
    _check_code(name, src, Path(result["code"]))
    return result["seconds_per_pair"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", help="a BOP dataset with a test split and pairs/test.json")
    ap.add_argument("baseline", nargs="?", help="a checkout (worktree) of the earlier commit")
    ap.add_argument("--pairs", type=int, default=None, help="the first N pairs (default 20; with --evaluate all)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--evaluate", action="store_true",
                    help="time whole `oryon evaluate --prior predicted` runs by their summary.json instead")
    ap.add_argument("--setting", action="append", default=[],
                    help='"NAME=override override ..." of this checkout (empty overrides: the default)')
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--overrides", default="[]", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        print(json.dumps(time_pairs(a.data, a.pairs, json.loads(a.overrides))))
        return
    if a.baseline is None or not (Path(a.baseline) / "src" / "oryon").is_dir():
        sys.exit("bench_against_commit: give a checkout of the earlier commit (its src/oryon must exist)")
    if (a.pairs is not None and a.pairs < 2) or a.rounds < 1:
        sys.exit("bench_against_commit: --pairs must be at least 2 (the first warms up) and --rounds at least 1")
    runs = {"earlier commit, lite": (Path(a.baseline).resolve() / "src", [])}
    for spec in a.setting or ["default="]:
        name, sep, overrides = spec.partition("=")
        if not sep or not name:
            sys.exit(f'bench_against_commit: --setting {spec!r}: write "NAME=overrides" ("NAME=" for the defaults)')
        runs[name] = (HERE, overrides.split())
    seconds = {name: [] for name in runs}
    for r in range(a.rounds):
        for name, (src, overrides) in runs.items():
            seconds[name].append(evaluate_setting(name, src, a.data, a.pairs, overrides) if a.evaluate
                                 else run_setting(name, src, a.data, a.pairs or 20, overrides))
            print(f"round {r + 1}/{a.rounds} {name}: {seconds[name][-1]:.3f} s/pair", file=sys.stderr, flush=True)
    base = sum(seconds["earlier commit, lite"]) / a.rounds
    for name, values in seconds.items():
        mean = sum(values) / a.rounds
        print(f"{name:30s} {mean:.3f} s/pair  x{mean / base:.2f}  (rounds: {', '.join(f'{v:.3f}' for v in values)})")


if __name__ == "__main__":
    main()
