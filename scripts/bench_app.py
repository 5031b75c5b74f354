"""Time one `oryon app` request on the bundled example pair against `oryon estimate` without its start-up.

estimate: the model is loaded once, then each run does what `oryon estimate` does after start-up
(load both views from files, run the pipeline, write pose.json and the pictures).
app: the demo server on 127.0.0.1 with the model loaded once; each run is one HTTP POST of
/api/estimate carrying the example's six files (base64), answered with masks, matches, pose figure,
pose.json and the 3D clouds. One warm-up run each, then the median of --runs. Prints both and the ratio.

    PYTHONPATH=src python scripts/bench_app.py --runs 5
"""
from __future__ import annotations

import argparse
import base64
import json
import statistics
import tempfile
import time
import urllib.request

from oryon.app.browser import running_demo_server
from oryon.app.service import EXAMPLE_FILES, FILE_KINDS, SIDES, DemoService
from oryon.data.view import load_view
from oryon.demo import example_dir
from oryon.pipeline import OryonPipeline, write_outputs


def time_estimate(runs: int, prompt: str) -> tuple[list[float], list[float]]:
    """Seconds per run of the whole estimate path, and of the pipeline call alone within it."""
    d = example_dir()
    pipe = OryonPipeline.from_pretrained("lite")
    out, pipeline = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs + 1):
            t0 = time.perf_counter()
            views = [load_view(d / f"{s}_rgb.png", d / f"{s}_depth.png", d / f"{s}_camera.json", name=s) for s in SIDES]
            t1 = time.perf_counter()
            result = pipe(*views, prompt)
            pipeline.append(time.perf_counter() - t1)
            write_outputs(tmp, *views, prompt, result)
            out.append(time.perf_counter() - t0)
    return out[1:], pipeline[1:]


def time_app(runs: int, prompt: str) -> list[float]:
    d = example_dir()
    payload = {"prompt": prompt, "model": "lite"}
    for side in SIDES:
        payload[side] = {kind: {"name": EXAMPLE_FILES[kind].format(side=side),
                                "data": base64.b64encode((d / EXAMPLE_FILES[kind].format(side=side)).read_bytes()).decode()}
                         for kind in FILE_KINDS}
    body = json.dumps(payload).encode()
    out = []
    with running_demo_server(DemoService()) as url:
        for _ in range(runs + 1):  # the first request loads the model
            t0 = time.perf_counter()
            req = urllib.request.Request(url + "/api/estimate", data=body, headers={"Content-Type": "application/json"})
            with urllib.request.urlopen(req, timeout=600) as resp:
                answer = json.loads(resp.read())
            out.append(time.perf_counter() - t0)
            if "error" in answer or not answer.get("ok"):
                raise SystemExit(f"the app failed: {answer.get('error') or answer.get('reason')}")
        print(f"app answer: {len(body) / 1e6:.1f} MB sent, {len(json.dumps(answer)) / 1e6:.1f} MB received")
    return out[1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    prompt = json.loads((example_dir() / "example.json").read_text())["prompt"]
    est, pipeline = time_estimate(args.runs, prompt)
    app = time_app(args.runs, prompt)
    m_est, m_app = statistics.median(est), statistics.median(app)
    print(f"oryon estimate without start-up: median {m_est:.2f} s ({', '.join(f'{t:.2f}' for t in est)})")
    print(f"  of which the pipeline call:    median {statistics.median(pipeline):.2f} s")
    print(f"oryon app request:               median {m_app:.2f} s ({', '.join(f'{t:.2f}' for t in app)})")
    print(f"ratio app / estimate: {m_app / m_est:.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
