"""Write the bundled demo pair (src/oryon/assets/example/) from a test pair of a synthetic benchmark.

    .venv/bin/python scripts/make_example.py data/bench [--pair-id N]

Without --pair-id it takes the test pair with the most GT correspondences.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from oryon.data.bop import BopDataset
from oryon.data.images import write_depth, write_image_atomic, write_mask
from oryon.io import write_json_atomic
from oryon.data.pairs import load_pairs, pairs_path

OUT = Path(__file__).resolve().parents[1] / "src" / "oryon" / "assets" / "example"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--pair-id", type=int, default=None)
    a = ap.parse_args()
    ds = BopDataset(a.data, a.split)
    pairs = load_pairs(pairs_path(a.data, a.split))
    pair = max(pairs, key=lambda p: p.n_matches) if a.pair_id is None else next(p for p in pairs if p.pair_id == a.pair_id)
    OUT.mkdir(parents=True, exist_ok=True)
    for side, scene, im, gt_idx in (("anchor", pair.scene_a, pair.im_a, pair.gt_idx_a),
                                    ("query", pair.scene_q, pair.im_q, pair.gt_idx_q)):
        cam = ds.camera(scene, im)
        write_mask(OUT / f"{side}_mask_gt.png", ds.mask_visib(scene, im, gt_idx))
        write_image_atomic(OUT / f"{side}_rgb.png", ds.rgb(scene, im))
        write_depth(OUT / f"{side}_depth.png", ds.depth(scene, im), depth_scale=0.1)
        write_json_atomic(OUT / f"{side}_camera.json", {"cam_K": cam["cam_K"].reshape(-1).tolist(), "depth_scale": 0.1})
    T_m2c_a = ds.gt(pair.scene_a, pair.im_a)[pair.gt_idx_a]["T_m2c"]
    mesh = ds.model(pair.obj_id)
    points = np.round(np.asarray(mesh.sample(3000, seed=0)), 1)
    meta = ds.objects.get(pair.obj_id, {})
    write_json_atomic(OUT / "example.json", {
        "prompt": pair.prompt, "object": meta.get("name"), "source": f"{a.data} {a.split} pair {pair.pair_id}",
        "licence": meta.get("licence"), "creator": meta.get("creator"),
        "T_aq_gt": pair.T_aq.tolist(), "T_m2c_anchor": T_m2c_a.tolist(), "model_points": points.tolist(),
    })
    print(f"wrote pair {pair.pair_id} ({pair.prompt!r}, {pair.n_matches} GT matches) to {OUT}")


if __name__ == "__main__":
    main()
