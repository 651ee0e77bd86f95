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


def times_interleaved(fns: dict, repeats: int, warmup: int = 10, before=None) -> dict[str, np.ndarray]:
    """As :func:`times` for each of ``fns`` (name -> callable), taken in turns (one call of each
    per round), so that a machine that slows down or speeds up during the run moves them all
    alike and their ratios hold. ``before`` (a callable, untimed) runs before every timed call:
    a rollout's simulator step before each policy call, so that each call meets the machine as a
    step leaves it (a call timed right after another policy's finds a running core, one after the
    simulator's step, whose render the caller waits for, a core just woken; the order would
    decide between them)."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    out = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            if before is not None:
                before()
            t = time.perf_counter()
            fn()
            out[name].append(time.perf_counter() - t)
    return {name: np.asarray(v) * 1000 for name, v in out.items()}


def summary(ms: np.ndarray) -> dict:
    """Median and 95th percentile, in ms."""
    return {"median_ms": round(float(np.median(ms)), 3), "p95_ms": round(float(np.percentile(ms, 95)), 3)}
