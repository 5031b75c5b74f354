"""Run independent pieces of one pose estimate in threads.

numpy, scipy's k-d trees and OpenCV release the GIL in their inner loops, so two threads on two cores
finish two independent pieces (the two views' segmentations, two halves of a batch of pose hypotheses)
in little more than the time of one. Results keep the order and values of the serial loop.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

# This module serves 2-piece work: more threads only contend. A process given fewer cores (an
# evaluation worker) lowers it.
WORKERS = max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


def map_threads(fn, *iterables) -> list:
    """[fn(*args) for args in zip(*iterables)], computed by `WORKERS` threads (with 1, in order in one)."""
    with ThreadPoolExecutor(WORKERS) as pool:
        return list(pool.map(fn, *iterables))


def map_halves(fn, batch: np.ndarray, *args, min_size: int = 8) -> np.ndarray:
    """fn(batch, *args) for a batch (S, ...) whose S items fn treats independently, computed as fn on two
    halves of the batch in two threads and concatenated along axis 0 (a batch under `min_size`, or one
    core, runs in one call: the threads would cost more than they save)."""
    if len(batch) < min_size or WORKERS < 2:
        return fn(batch, *args)
    half = (len(batch) + 1) // 2
    return np.concatenate(map_threads(lambda part: fn(part, *args), (batch[:half], batch[half:])))
