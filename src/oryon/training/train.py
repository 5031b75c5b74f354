"""`oryon train`: fusion + decoder on cached frozen-encoder features, with Lightning.

Resumable: Lightning's ``OUT/last.ckpt`` (written every 50 steps and when training ends) is picked up
when the same command runs again. The result
is ``OUT/oryon-<preset>.safetensors`` (trainable weights + model config) and ``OUT/train_log.json``.
Multi-GPU: Lightning's DDP (``--set devices=4``, or one process per GPU under torchrun / SLURM with
``--set strategy=ddp``); feature preparation, logging, checkpoints and the export run on rank zero only
(`oryon.training.distributed`).
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.errors import OryonInputError
from oryon.io import write_json_atomic
from oryon.model.losses import LossConfig
from oryon.training.module import AugmentConfig, OptimConfig

logger = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """Paper recipe: 20 epochs, batch 32, Adam 1e-4 -> 1e-5 cosine, wd 5e-4, lambda_P = lambda_N = 0.5,
    lambda_M = 1, flips (no colour jitter: training runs on cached encoder outputs). `limit` caps the number of training pairs."""

    preset: str = "lite"
    epochs: int = 20
    batch_size: int = 32
    num_matches: int = 256
    limit: int | None = None
    seed: int = 0
    precision: str = "32-true"
    accelerator: str = "auto"
    devices: str = "auto"
    strategy: str = "auto"
    num_workers: int = 0
    cache_dir: str | None = None
    clip_weights: str | None = None
    swin_weights: str | None = None
    catseg_weights: str | None = None
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)


def train(data_root: str | Path, out_dir: str | Path, cfg: TrainConfig | None = None, split: str = "train",
          progress: bool = True) -> Path:
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint

    from oryon.model import create_model
    from oryon.training.cache import FeatureCache
    from oryon.training.data import PairFeatureDataset, prepare
    from oryon.training.distributed import rank_zero_first
    from oryon.training.module import OryonLitModule

    cfg = cfg or TrainConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plist = pairs_path(data_root, split)
    if not plist.is_file():
        raise OryonInputError(f"no pair list {plist}: run `oryon synth {data_root} --split {split}` first")
    ds = BopDataset(data_root, split)
    pairs = load_pairs(plist)[: cfg.limit]
    L.seed_everything(cfg.seed, verbose=False)

    from oryon.model import EncoderWeights

    weights = EncoderWeights(clip=cfg.clip_weights, swin=cfg.swin_weights, catseg=cfg.catseg_weights)
    model = create_model(cfg.preset, encoder_weights=weights)
    # the fingerprint ties cached features to the encoder weights and to this dataset split
    cache = FeatureCache(cfg.cache_dir or out / "cache", model.cfg.encoder,
                         weights=f"{cfg.preset} {weights} {Path(data_root).resolve()} {split}")
    t0 = time.perf_counter()
    records = rank_zero_first(
        lambda is_zero: prepare(ds, pairs, cache, model, model.cfg.output_size, progress=progress and is_zero),
        cache.root, json.dumps([cache.fingerprint, [p.pair_id for p in pairs]], sort_keys=True))
    t_prepare = time.perf_counter() - t0
    if not records:
        raise OryonInputError("no training pair has GT matches")

    dataset = PairFeatureDataset(records, cache, cfg.num_matches, cfg.augment, cfg.seed)
    loader = torch.utils.data.DataLoader(dataset, batch_size=cfg.batch_size, shuffle=True,
                                         num_workers=cfg.num_workers, drop_last=len(dataset) > cfg.batch_size)

    class _EpochSeed(L.Callback):
        """New match / prompt / flip draws each epoch; remembers where a resumed run started."""

        start_step = 0

        def on_train_start(self, trainer, pl_module):
            self.start_step = trainer.global_step

        def on_train_epoch_start(self, trainer, pl_module):
            dataset.epoch = trainer.current_epoch

    epoch_seed = _EpochSeed()
    lit = OryonLitModule(model, cfg.loss, cfg.optim)
    trainer = L.Trainer(
        default_root_dir=out, max_epochs=cfg.epochs, precision=cfg.precision, accelerator=cfg.accelerator,
        devices=cfg.devices, strategy=cfg.strategy, logger=L.pytorch.loggers.CSVLogger(out, name="logs"), log_every_n_steps=5,
        callbacks=[ModelCheckpoint(dirpath=out, save_last=True, save_top_k=0, every_n_train_steps=50), epoch_seed],
        enable_progress_bar=progress, enable_model_summary=False,
    )
    resume = out / "last.ckpt"
    t0 = time.perf_counter()
    try:
        trainer.fit(lit, loader, ckpt_path=str(resume) if resume.is_file() else None)
    except SystemExit:
        if trainer.interrupted:
            raise KeyboardInterrupt from None
        raise
    trainer.save_checkpoint(resume)  # a rerun of a finished job resumes at its end instead of retraining
    t_fit = time.perf_counter() - t0
    ckpt = out / f"oryon-{cfg.preset}.safetensors"
    if not trainer.is_global_zero:  # DDP: rank zero writes the model and the log
        return ckpt
    lit.export(ckpt)
    steps = trainer.global_step
    log = {
        "config": asdict(cfg), "data": str(data_root), "split": split, "pairs": len(records),
        "prepare_seconds": t_prepare, "fit_seconds_this_run": t_fit, "epochs": trainer.current_epoch,
        "steps": steps, "samples_per_second": (steps - epoch_seed.start_step) * cfg.batch_size / max(t_fit, 1e-9),
        "final_metrics": {k: float(v) for k, v in trainer.callback_metrics.items()},
        "trainable_parameters": model.num_trainable_parameters(), "world_size": trainer.world_size,
    }
    write_json_atomic(out / "train_log.json", log)
    logger.info("trained: %s", json.dumps({k: log[k] for k in ("pairs", "epochs", "steps", "prepare_seconds",
                                                               "fit_seconds_this_run", "samples_per_second")}))
    return ckpt
