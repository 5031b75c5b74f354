"""Multi-process training (DDP on several GPUs): the one-time work runs on rank zero only.

Under torchrun / SLURM every rank runs `oryon train` from the start; under Lightning's own launcher
(`--set devices=4`) the other ranks start when rank zero reaches `fit`. Either way, rank zero fills the
feature cache and writes a marker; the other ranks wait for it and then only read the cache.
Logging, checkpoints and the exported model are written by rank zero (see `oryon.training.train`).
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Callable, TypeVar

from oryon.errors import OryonInputError
from oryon.io import write_json_atomic

T = TypeVar("T")
POLL_SECONDS = 1.0


def global_rank() -> int:
    """This process's rank as the launcher set it (RANK, SLURM_PROCID, ...); 0 when not distributed."""
    from lightning.pytorch.utilities import rank_zero_only

    return int(getattr(rank_zero_only, "rank", 0) or 0)


def rank_zero_first(work: Callable[[bool], T], marker_dir: Path, key: str, timeout_s: float = 24 * 3600.0) -> T:
    """Run `work(is_zero)` on rank zero, then on the other ranks once rank zero has finished.

    `key` identifies the work's result (e.g. the cache fingerprint and pair ids): a marker written for
    the same key by an earlier run counts as done. Other ranks call `work(False)` after the marker
    appears (it must then find everything cached); waiting longer than `timeout_s` is an error.
    """
    marker = Path(marker_dir) / f"prepared-{hashlib.sha1(key.encode()).hexdigest()[:16]}.json"
    if global_rank() == 0:
        result = work(True)
        write_json_atomic(marker, {"key": key, "time": time.time()})
        return result
    start = time.monotonic()
    while not marker.is_file():
        if time.monotonic() - start > timeout_s:
            raise OryonInputError(f"rank {global_rank()}: rank zero did not finish preparing in {timeout_s:.0f} s "
                                  f"(no {marker})")
        time.sleep(POLL_SECONDS)
    if json.loads(marker.read_text()).get("key") != key:
        raise OryonInputError(f"{marker} belongs to another preparation")
    return work(False)
