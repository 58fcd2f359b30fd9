"""The per-call timing harness the Python-level comparisons share.

Both sides of a comparison run in this one process, interleaved in blocks (ABBA order, so no
side always goes first), with the garbage collector off while timing; each call is timed on
its own (`perf_counter_ns`), so medians and tails come from per-call samples.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Stats", "rel", "time_interleaved", "timer_floor_us"]


@dataclass(frozen=True)
class Stats:
    median_us: float
    p99_us: float


def rel(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Largest absolute difference relative to the largest entry of the reference `b`."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))


def time_interleaved(
    fns: Sequence[tuple[str, Callable[[], object]]], calls: int, warmup: int, block: int
) -> dict[str, Stats]:
    """Per-call times of each named function, all interleaved in blocks of `block` calls."""
    for _, fn in fns:
        for _ in range(warmup):
            fn()
    samples = {key: np.empty(calls, dtype=np.int64) for key, _ in fns}
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        done = 0
        rnd = 0
        while done < calls:
            k = min(block, calls - done)
            order = fns if rnd % 2 == 0 else fns[::-1]
            for key, fn in order:
                buf = samples[key]
                for i in range(done, done + k):
                    t0 = clock()
                    fn()
                    buf[i] = clock() - t0
            done += k
            rnd += 1
    finally:
        gc.enable()
    return {
        key: Stats(float(np.median(s)) / 1e3, float(np.percentile(s, 99)) / 1e3)
        for key, s in samples.items()
    }


def timer_floor_us(calls: int) -> float:
    """Median cost of timing an empty Python call the same way (included in every number)."""

    def noop() -> None:
        return None

    clock = time.perf_counter_ns
    s = np.empty(calls, dtype=np.int64)
    for i in range(calls):
        t0 = clock()
        noop()
        s[i] = clock() - t0
    return float(np.median(s)) / 1e3
