"""Does the mask follow the prompt? On test images with several visible objects, predict the mask
for the prompt of one object and for the prompt of a distractor in the same image.

    .venv/bin/python scripts/bench_prompt_following.py data/bench [--images 60] [--model lite] [--set KEY=VALUE]
        [--network-prompt object]

`--network-prompt object` gives the network the word "object" (or another variant of
`oryon.data.prompts`) while mask refinement reads the object's description: on a validation split, where
the network knows every object, this measures how far refinement's own prompt cues (colour, size and
shape words, class grounding) follow the prompt, as they must where the network knows nothing of it.

Prints, over (image, target, distractor) triplets: mean IoU of the mask with the named object and
with the other one, how often the mask overlaps the named object more than the distractor, and how
often switching the prompt to the distractor moves the mask onto it.
"""
from __future__ import annotations

import argparse

import numpy as np

from oryon.data.bop import BopDataset
from oryon.data.prompts import PROMPT_VARIANTS, prompt_variant
from oryon.metrics import mask_iou
from oryon.pipeline import OryonPipeline


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--images", type=int, default=60)
    ap.add_argument("--model", default="lite")
    ap.add_argument("--min-visib", type=float, default=0.6)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="pipeline setting (repeatable)")
    ap.add_argument("--network-prompt", default="full", choices=PROMPT_VARIANTS,
                    help="the prompt variant the network sees (mask refinement reads the description)")
    a = ap.parse_args()
    ds = BopDataset(a.data, a.split)
    pipe = OryonPipeline.from_pretrained(a.model, overrides=a.set)
    rng = np.random.default_rng(0)
    rows = []
    images = [(s, i) for s in ds.scene_ids() for i in ds.image_ids(s)]
    for k in rng.permutation(len(images)):
        if len(rows) >= a.images:
            break
        s, i = images[k]
        visible = [(g, ann["obj_id"]) for g, (ann, info) in enumerate(zip(ds.gt(s, i), ds.gt_info(s, i)))
                   if info["visib_fract"] >= a.min_visib and info["px_count_visib"] > 1500
                   and ds.objects.get(ann["obj_id"], {}).get("description")]
        if len(visible) < 2:
            continue
        (g_t, o_t), (g_d, o_d) = [visible[j] for j in rng.choice(len(visible), 2, replace=False)]
        if ds.objects[o_t]["description"] == ds.objects[o_d]["description"]:
            continue
        view = ds.view(s, i)
        gt_t, gt_d = ds.mask_visib(s, i, g_t), ds.mask_visib(s, i, g_d)

        def mask(obj_id: int) -> np.ndarray:
            meta = ds.objects[obj_id]
            probs = pipe.predict_probabilities(view, view, prompt_variant(meta, a.network_prompt))
            return pipe.pair_masks(*probs, *pipe.smoothed_views(view, view), meta["description"])[0]

        m_t, m_d = mask(o_t), mask(o_d)
        rows.append({"iou_named_t": mask_iou(m_t, gt_t), "iou_other_t": mask_iou(m_t, gt_d),
                     "iou_named_d": mask_iou(m_d, gt_d), "iou_other_d": mask_iou(m_d, gt_t)})
        print(f"scene {s} im {i}: {ds.objects[o_t]['description']!r}: IoU {rows[-1]['iou_named_t']:.2f} "
              f"(distractor {rows[-1]['iou_other_t']:.2f}) | {ds.objects[o_d]['description']!r}: "
              f"IoU {rows[-1]['iou_named_d']:.2f} (other {rows[-1]['iou_other_d']:.2f})")
    r = {k: np.array([x[k] for x in rows]) for k in rows[0]}
    named = np.concatenate([r["iou_named_t"], r["iou_named_d"]])
    other = np.concatenate([r["iou_other_t"], r["iou_other_d"]])
    moved = (r["iou_named_d"] > r["iou_other_d"]) & (r["iou_named_t"] > r["iou_other_t"])
    print(f"\n{len(rows)} images, {2 * len(rows)} prompts")
    print(f"mean IoU with the named object {named.mean():.3f}, with the other object {other.mean():.3f}")
    print(f"mask overlaps the named object more than the other: {100 * (named > other).mean():.1f}% of prompts")
    print(f"switching the prompt to the distractor moves the mask onto it: {100 * moved.mean():.1f}% of images")


if __name__ == "__main__":
    main()
