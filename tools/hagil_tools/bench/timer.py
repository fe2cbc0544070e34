"""The one timer of the benchmarks: median over many calls, after a warm-up, in microseconds."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def median_us(fn: Callable[[], object], n: int, warmup: int = 20) -> float:
    """Median wall time of ``fn()`` in µs; the median, because a noisy machine adds a long tail."""
    for _ in range(min(warmup, n)):
        fn()
    times = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t
    return float(np.median(times) * 1e6)
