"""`oryon train`: fusion + decoder on cached frozen-encoder features, with Lightning.

Resumable: Lightning's ``OUT/last.ckpt`` (written every ``checkpoint_seconds``, on Ctrl-C and when
training ends) is picked up when the same command runs again; ``OUT/train_settings.json`` records the
settings the weights are trained with, and a rerun with other ones is refused. The result
is ``OUT/oryon-<preset>.safetensors`` (trainable weights + model config), one per epoch in
``OUT/epochs/`` (to choose the epoch on validation data), and ``OUT/train_log.json``.
Multi-GPU: Lightning's DDP (``--set devices=4``, or one process per GPU under torchrun / SLURM with
``--set strategy=ddp``); feature preparation, logging, checkpoints and the export run on rank zero only
(`oryon.training.distributed`).
"""
from __future__ import annotations

import json
import logging
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import timedelta
from pathlib import Path

import torch

from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.errors import OryonInputError
from oryon.io import check_output_dir, files_digest, read_json, write_json_atomic
from oryon.model.losses import LossConfig
from oryon.settings import setting, torch_device_problem, validate_settings
from oryon.training.module import AugmentConfig, OptimConfig

logger = logging.getLogger(__name__)


PRECISIONS = ("32-true", "16-mixed", "bf16-mixed", "64-true", "bf16-true", "16-true")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")
STRATEGIES = ("auto", "ddp", "ddp_spawn", "ddp_find_unused_parameters_true")  # Lightning's, one GPU or DDP


def _accelerator_problem(name: str) -> str | None:
    return torch_device_problem({"gpu": "cuda"}.get(name, name)) if name not in ("auto", "cpu") else None


@dataclass
class TrainConfig:
    """Paper recipe: 20 epochs, batch 32, Adam 1e-4 -> 1e-5 cosine, wd 5e-4, lambda_P = lambda_N = 0.5,
    lambda_M = 1, flips, colour jitter (as encoded augmented copies: training runs on cached encoder
    outputs, see `AugmentConfig`). `limit` caps the number of training pairs."""

    preset: str = setting("lite", choices=("lite", "paper"))
    epochs: int = setting(20, ge=1)
    batch_size: int = setting(32, ge=1)
    num_matches: int = setting(256, ge=1)
    limit: int | None = setting(None, ge=1)
    seed: int = setting(0, ge=0)
    precision: str = setting("32-true", choices=PRECISIONS)
    accelerator: str = setting("auto", choices=ACCELERATORS, check=_accelerator_problem)
    devices: str = "auto"
    strategy: str = setting("auto", choices=STRATEGIES)
    num_workers: int = setting(0, ge=0)
    checkpoint_seconds: float = setting(300.0, gt=0.0)  # OUT/last.ckpt is refreshed this often (and on Ctrl-C)
    cache_dir: str | None = None
    clip_weights: str | None = None
    swin_weights: str | None = None
    catseg_weights: str | None = None
    init_checkpoint: str | None = None  # fine-tune: fusion + decoder start from this Oryon checkpoint (file or "oryon-lite")
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        validate_settings(self)


# may change between runs of one training job: how long it runs and where it runs
_RUN_ONLY = ("epochs", "num_workers", "cache_dir", "accelerator", "devices", "strategy",
             "checkpoint_seconds")


def _claim_run(out: Path, cfg: TrainConfig, data_root, split: str, plist: Path) -> dict:
    """The settings the weights in OUT are trained with: recorded by the first run in
    OUT/train_settings.json; a rerun (resume) with other ones is refused, since its weights would
    come from a mix of both."""
    settings = {"config": {k: v for k, v in asdict(cfg).items() if k not in _RUN_ONLY}, "split": split,
                "pairs_sha256": files_digest([plist])}
    settings = json.loads(json.dumps(settings))
    stamp = out / "train_settings.json"
    if stamp.is_file():
        old = read_json(stamp)
        if old != settings:
            diff = [k for k in settings["config"] if not isinstance(old, dict) or
                    old.get("config", {}).get(k) != settings["config"][k]]
            diff += [k for k in ("split", "pairs_sha256") if not isinstance(old, dict) or old.get(k) != settings[k]]
            raise OryonInputError(f"{out} holds a training run with other settings ({', '.join(diff)}): "
                                  "use another --out, or the same settings to resume")
    elif (out / "last.ckpt").is_file():
        raise OryonInputError(f"{out} holds a checkpoint of unknown settings: use another --out")
    write_json_atomic(stamp, settings)
    return settings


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
    out = check_output_dir(out_dir)
    plist = pairs_path(data_root, split)
    if not plist.is_file():
        raise OryonInputError(f"no pair list {plist}: run `oryon synth {data_root} --split {split}` first")
    settings = _claim_run(out, cfg, data_root, split, plist)
    ds = BopDataset(data_root, split)
    pairs = load_pairs(plist)[: cfg.limit]
    L.seed_everything(cfg.seed, verbose=False)

    from oryon.model import EncoderWeights

    weights = EncoderWeights(clip=cfg.clip_weights, swin=cfg.swin_weights, catseg=cfg.catseg_weights)
    model = create_model(cfg.preset, cfg.init_checkpoint, encoder_weights=weights)
    # the fingerprint ties cached features to the encoder weights and to this dataset split
    cache = FeatureCache(cfg.cache_dir or out / "cache", model.cfg.encoder,
                         weights=f"{cfg.preset} {weights} {Path(data_root).resolve()} {split}")
    t0 = time.perf_counter()
    records = rank_zero_first(
        lambda is_zero: prepare(ds, pairs, cache, model, model.cfg.output_size, progress=progress and is_zero,
                                augment=cfg.augment, seed=cfg.seed),
        cache.root, json.dumps([cache.fingerprint, [p.pair_id for p in pairs], asdict(cfg.augment), cfg.seed],
                               sort_keys=True))
    t_prepare = time.perf_counter() - t0
    if not records:
        raise OryonInputError("no training pair has GT matches")

    dataset = PairFeatureDataset(records, cache, cfg.num_matches, cfg.augment, cfg.seed, cfg.epochs)
    loader = torch.utils.data.DataLoader(dataset, batch_size=cfg.batch_size, shuffle=True,
                                         num_workers=cfg.num_workers, drop_last=len(dataset) > cfg.batch_size)

    class _EpochSeed(L.Callback):
        """New match / prompt / flip draws each epoch; remembers where a resumed run started."""

        start_step = 0

        def on_train_start(self, trainer, pl_module):
            self.start_step = trainer.global_step

        def on_train_epoch_start(self, trainer, pl_module):
            dataset.epoch = trainer.current_epoch

    class _SaveOnInterrupt(L.Callback):
        """Ctrl-C: save OUT/last.ckpt where training stopped, so that the rerun continues from there.

        The signal only sets a flag and the stop happens between two steps: raised anywhere, Ctrl-C can
        land inside a native reader (safetensors turns it into a ValueError) and end in a traceback."""

        requested, previous = False, None

        def _request(self, signum, frame):
            self.requested = True

        def on_fit_start(self, trainer, pl_module):
            if threading.current_thread() is threading.main_thread():
                self.previous = signal.signal(signal.SIGINT, self._request)

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            if self.requested:
                raise KeyboardInterrupt

        def _restore(self):
            if self.previous is not None:
                signal.signal(signal.SIGINT, self.previous)
                self.previous = None

        def on_fit_end(self, trainer, pl_module):
            self._restore()

        def on_exception(self, trainer, pl_module, exception):
            self._restore()
            if isinstance(exception, KeyboardInterrupt):
                trainer.save_checkpoint(resume)

    class _ExportEpochs(L.Callback):
        """OUT/epochs/oryon-<preset>-epoch<N>.safetensors after each epoch, to choose the epoch on a
        validation split afterwards (`oryon evaluate --model PATH`)."""

        def on_train_epoch_end(self, trainer, pl_module):
            if trainer.is_global_zero:
                pl_module.export(out / "epochs" / f"oryon-{cfg.preset}-epoch{trainer.current_epoch + 1}.safetensors")

    epoch_seed = _EpochSeed()
    resume = out / "last.ckpt"
    lit = OryonLitModule(model, cfg.loss, cfg.optim)
    trainer = L.Trainer(
        default_root_dir=out, max_epochs=cfg.epochs, precision=cfg.precision, accelerator=cfg.accelerator,
        devices=cfg.devices, strategy=cfg.strategy,
        logger=L.pytorch.loggers.CSVLogger(out, name="logs"), log_every_n_steps=5,
        callbacks=[ModelCheckpoint(dirpath=out, save_last=True, save_top_k=0,
                                   train_time_interval=timedelta(seconds=cfg.checkpoint_seconds)),
                   epoch_seed, _SaveOnInterrupt(), _ExportEpochs()],
        enable_progress_bar=progress, enable_model_summary=False,
    )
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
        "config": asdict(cfg), "trained_with": settings, "data": str(data_root), "split": split,
        "pairs": len(records), "resumed_from_step": epoch_seed.start_step,
        "prepare_seconds": t_prepare, "fit_seconds_this_run": t_fit, "epochs": trainer.current_epoch,
        "steps": steps, "samples_per_second": (steps - epoch_seed.start_step) * cfg.batch_size / max(t_fit, 1e-9),
        "final_metrics": {k: float(v) for k, v in trainer.callback_metrics.items()},
        "trainable_parameters": model.num_trainable_parameters(), "world_size": trainer.world_size,
    }
    write_json_atomic(out / "train_log.json", log)
    logger.info("trained: %s", json.dumps({k: log[k] for k in ("pairs", "epochs", "steps", "prepare_seconds",
                                                               "fit_seconds_this_run", "samples_per_second")}))
    return ckpt
