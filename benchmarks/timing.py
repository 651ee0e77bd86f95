"""Wall-clock timing shared by the benchmarks: repeated calls after a warm-up, in ms."""

from __future__ import annotations

import time

import numpy as np


def times(fn, repeats: int, warmup: int = 10) -> np.ndarray:
    """``repeats`` wall times of ``fn()`` in ms, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return np.asarray(out) * 1000


def summary(ms: np.ndarray) -> dict:
    """Median and 95th percentile, in ms."""
    return {"median_ms": round(float(np.median(ms)), 3), "p95_ms": round(float(np.percentile(ms, 95)), 3)}
