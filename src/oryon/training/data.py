"""Training samples from a BOP dataset with a pair list: cached encoder features, GT masks and matches.

`prepare` runs once per dataset (resumable): it encodes every image of the pairs with the frozen
encoders, encodes every prompt variant (description and its synonym substitutions), and stores the
GT correspondences of each pair on the output grid. `PairFeatureDataset` then serves the batch dict
documented in `oryon.training.module`.
"""
from __future__ import annotations

import hashlib
import re

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from oryon.data.bop import BopDataset
from oryon.data.images import resize_mask
from oryon.data.pairs import Pair, gt_correspondences
from oryon.io import atomic_write
from oryon.model.oryon import pixels_to_grid
from oryon.training.cache import FeatureCache
from oryon.training.module import AugmentConfig, augment_sample


def image_key(pair_side: tuple[int, int]) -> str:
    return f"{pair_side[0]:06d}_{pair_side[1]:06d}"


def prompt_variants(pair: Pair, meta: dict) -> list[str]:
    """The pair's prompt and, for synonym substitution, the same prompt with each synonym as the name."""
    variants = [pair.prompt]
    name = (meta.get("name") or "").lower()
    if name:
        pattern = re.compile(re.escape(name), re.I)
        if pattern.search(pair.prompt):
            variants += [pattern.sub(s, pair.prompt, count=1) for s in meta.get("synonyms", []) if s]
    return variants


def _mask_on_grid(mask: np.ndarray, size: int) -> torch.Tensor:
    """(H, W) bool -> (1, S, S) float {0, 1}, with the same rule the pipeline applies to given masks."""
    return torch.from_numpy(resize_mask(mask, (size, size)).astype(np.float32))[None]


def prepare(ds: BopDataset, pairs: list[Pair], cache: FeatureCache, model, out_size: int,
            progress: bool = True) -> list[dict]:
    """Fill the feature cache and compute per-pair targets. Returns one record per usable pair:
    {"pair", "key_a", "key_q", "prompts", "mask_a", "mask_q", "uv_a", "uv_q"} (uv on the S x S grid)."""
    keys = sorted({(p.scene_a, p.im_a) for p in pairs} | {(p.scene_q, p.im_q) for p in pairs})
    cache.fill_images(model.image_encoder, ((image_key(k), (lambda k=k: ds.rgb(*k))) for k in keys),
                      progress=progress)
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
        records.append({
            "pair": p, "key_a": image_key((p.scene_a, p.im_a)), "key_q": image_key((p.scene_q, p.im_q)),
            "prompts": prompt_variants(p, ds.objects.get(p.obj_id, {})),
            "mask_a": _mask_on_grid(mask_a, out_size), "mask_q": _mask_on_grid(mask_q, out_size),
            "uv_a": pixels_to_grid(t["uv_a"].astype(np.float32), mask_a.shape, (out_size, out_size)),
            "uv_q": pixels_to_grid(t["uv_q"].astype(np.float32), mask_q.shape, (out_size, out_size)),
        })
    cache.fill_texts(model.text_encoder, sorted({s for r in records for s in r["prompts"]}))
    return records


class PairFeatureDataset(Dataset):
    """Serves training samples (unbatched dicts with the keys of `oryon.training.module`).

    Each access samples `num_matches` GT matches (padded when fewer), one prompt variant
    (synonym substitution) and, when `augment`, random flips per view.
    """

    def __init__(self, records: list[dict], cache: FeatureCache, num_matches: int = 256,
                 augment: AugmentConfig | None = AugmentConfig(), seed: int = 0):
        self.records, self.cache, self.num_matches, self.augment = records, cache, num_matches, augment
        self.seed = seed
        self.epoch = 0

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
        prompt = r["prompts"][0] if len(r["prompts"]) == 1 or rng.random() < 0.5 else \
            r["prompts"][1 + rng.integers(len(r["prompts"]) - 1)]
        sample = {
            "enc_a": self.cache.get_image(r["key_a"]), "enc_q": self.cache.get_image(r["key_q"]),
            "text": self.cache.get_text(prompt),
            "mask_a": r["mask_a"], "mask_q": r["mask_q"],
            "match_a": torch.from_numpy(match_a), "match_q": torch.from_numpy(match_q),
            "match_valid": torch.from_numpy(valid),
        }
        if self.augment is not None:
            g = torch.Generator().manual_seed(int(rng.integers(2 ** 31)))
            sample = augment_sample(sample, self.augment, g)
        return sample
