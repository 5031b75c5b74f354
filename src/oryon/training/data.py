"""Training samples from a BOP dataset with a pair list: cached encoder features, GT masks and matches.

`prepare` runs once per dataset (resumable): it encodes every image of the pairs with the frozen
encoders, and the augmented copies of each pair (`oryon.data.augment`: photometric jitter, and the
target recoloured in both views with its prompt rewritten), encodes every prompt variant
(description and its synonym substitutions), and stores the GT correspondences of each pair on the
output grid; with prompt switching, also the masks and prompts of the other objects of each view.
`PairFeatureDataset` then serves the batch dict documented in `oryon.training.module`.
"""
from __future__ import annotations

import hashlib
import re

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from oryon.data.augment import draw_recolouring, photometric_jitter, recolour_prompt, rotate_hue
from oryon.data.bop import BopDataset
from oryon.data.images import resize_mask
from oryon.data.pairs import MIN_PX_VISIB, MIN_VISIB_FRACT, Pair, gt_correspondences, object_prompt, visible_enough
from oryon.io import atomic_write
from oryon.model.oryon import pixels_to_grid
from oryon.training.cache import FeatureCache
from oryon.training.module import AugmentConfig, augment_sample, crop_around_target


def image_key(pair_side: tuple[int, int]) -> str:
    return f"{pair_side[0]:06d}_{pair_side[1]:06d}"


def prompt_variants(prompt: str, meta: dict) -> list[str]:
    """The prompt and, for synonym substitution, the same prompt with each synonym as the name."""
    variants = [prompt]
    name = (meta.get("name") or "").lower()
    if name:
        pattern = re.compile(re.escape(name), re.I)
        if pattern.search(prompt):
            variants += [pattern.sub(s, prompt, count=1) for s in meta.get("synonyms", []) if s]
    return variants


def _target_pixels(ds: BopDataset, scene: int, im: int, gt_idx: int, rng: np.random.Generator,
                   n: int = 400) -> np.ndarray:
    """Up to n (N, 3) uint8 colours of the target's visible pixels in one view (a random sample)."""
    pixels = ds.rgb(scene, im)[ds.mask_visib(scene, im, gt_idx)]
    return pixels[rng.choice(len(pixels), min(n, len(pixels)), replace=False)] if len(pixels) else pixels


def augmented_copies(ds: BopDataset, p: Pair, augment: AugmentConfig | None, seed: int) -> list[dict]:
    """The augmented copies of pair `p`: {"key_a", "key_q", "prompt", "load_a", "load_q"} each, where
    load_* makes the augmented RGB. Both views share one recolouring (it is the same object) and get
    their own photometric jitter. Keys name the settings, so other settings never reuse an entry."""
    if augment is None or augment.copies == 0:
        return []
    copies = []
    for c in range(1, augment.copies + 1):
        rng = np.random.default_rng((seed, p.pair_id, c))
        degrees = draw_recolouring(p.prompt, augment.colour, rng)
        tag = hashlib.sha1(repr((augment.colour, seed, p.pair_id, c, degrees)).encode()).hexdigest()[:10]
        view_seeds = rng.integers(2 ** 31, size=2)

        def load(scene, im, gt_idx, view_seed, degrees=degrees):
            rgb = ds.rgb(scene, im)
            if degrees is not None:
                rgb = rotate_hue(rgb, degrees, ds.mask_visib(scene, im, gt_idx))
            return photometric_jitter(rgb, augment.colour, np.random.default_rng(view_seed))

        prompt = p.prompt
        if degrees is not None:  # the words follow the target's own pixels in both views
            pixels = np.concatenate([_target_pixels(ds, *v, rng) for v in ((p.scene_a, p.im_a, p.gt_idx_a),
                                                                             (p.scene_q, p.im_q, p.gt_idx_q))])
            prompt = recolour_prompt(p.prompt, degrees, pixels)
        copies.append({
            "key_a": f"{image_key((p.scene_a, p.im_a))}~{tag}a", "key_q": f"{image_key((p.scene_q, p.im_q))}~{tag}q",
            "prompt": prompt,
            "load_a": lambda a=(p.scene_a, p.im_a, p.gt_idx_a, view_seeds[0]), load=load: load(*a),
            "load_q": lambda q=(p.scene_q, p.im_q, p.gt_idx_q, view_seeds[1]), load=load: load(*q)})
    return copies


def _mask_on_grid(mask: np.ndarray, size: int) -> torch.Tensor:
    """(H, W) bool -> (1, S, S) float {0, 1}, with the same rule the pipeline applies to given masks."""
    return torch.from_numpy(resize_mask(mask, (size, size)).astype(np.float32))[None]


def visible_objects(ds: BopDataset, scene: int, im: int, out_size: int, min_visib_fract: float = MIN_VISIB_FRACT,
                    min_px_visib: int = MIN_PX_VISIB) -> list[dict]:
    """The objects seen well enough in one image (the pair sampler's thresholds), as prompt-switch
    targets: {"gt_idx", "mask": (1, S, S) bool on the output grid, "prompts": its prompt variants}."""
    found = []
    for g, (ann, info) in enumerate(zip(ds.gt(scene, im), ds.gt_info(scene, im))):
        if visible_enough(info, min_visib_fract, min_px_visib):
            meta = ds.objects.get(ann["obj_id"], {})
            found.append({"gt_idx": g, "mask": _mask_on_grid(ds.mask_visib(scene, im, g), out_size).bool(),
                          "prompts": prompt_variants(object_prompt(ds, ann["obj_id"]), meta)})
    return found


def prepare(ds: BopDataset, pairs: list[Pair], cache: FeatureCache, model, out_size: int,
            progress: bool = True, augment: AugmentConfig | None = None, seed: int = 0) -> list[dict]:
    """Fill the feature cache and compute per-pair targets. Returns one record per usable pair:
    {"pair", "copies", "mask_a", "mask_q", "uv_a", "uv_q", "others_a", "others_q"} (uv on the S x S
    grid); "copies" lists {"key_a", "key_q", "prompts"} of the original (first) and of each augmented
    copy; "others_*" the `visible_objects` of that view but its target (empty without switching)."""
    keys = sorted({(p.scene_a, p.im_a) for p in pairs} | {(p.scene_q, p.im_q) for p in pairs})
    extra = {p.pair_id: augmented_copies(ds, p, augment, seed) for p in pairs}
    images = [(image_key(k), (lambda k=k: ds.rgb(*k))) for k in keys]
    images += [(c[f"key_{v}"], c[f"load_{v}"]) for cs in extra.values() for c in cs for v in "aq"]
    cache.fill_images(model.image_encoder, images, progress=progress)
    switching = augment is not None and augment.switch_prob > 0
    visible = {k: visible_objects(ds, *k, out_size) for k in tqdm(keys, desc="object masks", disable=not progress)
               } if switching else {}
    records = []
    for p in tqdm(pairs, desc="GT matches", disable=not progress):
        key = hashlib.sha1(repr((p.scene_a, p.im_a, p.gt_idx_a, p.scene_q, p.im_q, p.gt_idx_q)).encode()).hexdigest()[:10]
        target = cache.root / "targets" / f"{p.pair_id:06d}-{key}.npz"
        if not target.is_file():
            uv_a, uv_q = gt_correspondences(ds, p)
            atomic_write(target, lambda tmp: np.savez(tmp, uv_a=uv_a, uv_q=uv_q))
        t = np.load(target)
        if len(t["uv_a"]) == 0:
            continue
        mask_a = ds.mask_visib(p.scene_a, p.im_a, p.gt_idx_a)
        mask_q = ds.mask_visib(p.scene_q, p.im_q, p.gt_idx_q)
        meta = ds.objects.get(p.obj_id, {})
        copies = [{"key_a": image_key((p.scene_a, p.im_a)), "key_q": image_key((p.scene_q, p.im_q)), "prompt": p.prompt},
                  *extra[p.pair_id]]
        records.append({
            "pair": p, "copies": [{"key_a": c["key_a"], "key_q": c["key_q"], "prompts": prompt_variants(c["prompt"], meta)}
                                  for c in copies],
            "mask_a": _mask_on_grid(mask_a, out_size), "mask_q": _mask_on_grid(mask_q, out_size),
            "uv_a": pixels_to_grid(t["uv_a"].astype(np.float32), mask_a.shape, (out_size, out_size)),
            "uv_q": pixels_to_grid(t["uv_q"].astype(np.float32), mask_q.shape, (out_size, out_size)),
            "others_a": [o for o in visible.get((p.scene_a, p.im_a), []) if o["gt_idx"] != p.gt_idx_a],
            "others_q": [o for o in visible.get((p.scene_q, p.im_q), []) if o["gt_idx"] != p.gt_idx_q],
        })
    prompts = {s for r in records for c in r["copies"] for s in c["prompts"]}
    prompts |= {s for objects in visible.values() for o in objects for s in o["prompts"]}
    cache.fill_texts(model.text_encoder, sorted(prompts))
    return records


class PairFeatureDataset(Dataset):
    """Serves training samples (unbatched dicts with the keys of `oryon.training.module`).

    Each access samples one copy of the pair (the original or an augmented one), `num_matches` GT
    matches (padded when fewer), one prompt variant (synonym substitution) and, when `augment`,
    random flips per view. With probability `augment.switch_prob` it is instead a prompt switch: one
    view paired with itself, prompted with another object of that view, whose mask is the target and
    whose cells match themselves (the flips make that a real correspondence task).
    """

    def __init__(self, records: list[dict], cache: FeatureCache, num_matches: int = 256,
                 augment: AugmentConfig | None = AugmentConfig(), seed: int = 0, epochs: int = 1):
        self.records, self.cache, self.num_matches, self.augment = records, cache, num_matches, augment
        self.seed, self.epochs = seed, epochs
        self.epoch = 0

    @property
    def cropping(self) -> bool:
        """Whether this epoch trains on crops (all but the last `augment.full_epochs`)."""
        a = self.augment
        return a is not None and a.crop_tokens > 0 and self.epoch < self.epochs - a.full_epochs

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> dict:
        r = self.records[i]
        rng = np.random.default_rng((self.seed, self.epoch, i))
        n = len(r["uv_a"])
        idx = rng.choice(n, min(n, self.num_matches), replace=False)
        match_a = np.zeros((self.num_matches, 2), np.float32)
        match_q = np.zeros((self.num_matches, 2), np.float32)
        valid = np.zeros(self.num_matches, bool)
        match_a[: len(idx)], match_q[: len(idx)], valid[: len(idx)] = r["uv_a"][idx], r["uv_q"][idx], True
        copy = r["copies"][rng.integers(len(r["copies"]))]
        keys, prompts, masks = (copy["key_a"], copy["key_q"]), copy["prompts"], (r["mask_a"], r["mask_q"])
        # no draw without switching, so that earlier recipes sample as before
        switch = self.augment is not None and self.augment.switch_prob > 0 and rng.random() < self.augment.switch_prob
        view = "aq"[rng.integers(2)] if switch else ""
        if switch and r[f"others_{view}"]:
            other = r[f"others_{view}"][rng.integers(len(r[f"others_{view}"]))]
            keys, prompts, masks = (copy[f"key_{view}"],) * 2, other["prompts"], (other["mask"].float(),) * 2
            cells = torch.nonzero(other["mask"][0]).numpy()[:, ::-1].astype(np.float32)  # (n, 2) as (u, v)
            idx = rng.choice(len(cells), min(len(cells), self.num_matches), replace=False)
            valid[:] = False
            match_a[: len(idx)], match_q[: len(idx)], valid[: len(idx)] = cells[idx], cells[idx], True
        prompt = prompts[0] if len(prompts) == 1 or rng.random() < 0.5 else prompts[1 + rng.integers(len(prompts) - 1)]
        sample = {
            "enc_a": self.cache.get_image(keys[0]), "enc_q": self.cache.get_image(keys[1]),
            "text": self.cache.get_text(prompt),
            "mask_a": masks[0], "mask_q": masks[1],
            "match_a": torch.from_numpy(match_a), "match_q": torch.from_numpy(match_q),
            "match_valid": torch.from_numpy(valid),
        }
        if self.augment is not None:
            g = torch.Generator().manual_seed(int(rng.integers(2 ** 31)))
            sample = augment_sample(sample, self.augment, g)
            if self.cropping:
                sample = crop_around_target(sample, self.augment.crop_tokens, self.augment.crop_target_prob, g)
        return sample
