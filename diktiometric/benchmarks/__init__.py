"""Speed benchmarks, one module per subject: ``run(repeats: int) -> dict`` of figures.

Run by ``diktiometric bench SUBJECT``; numbers are reported, never asserted in tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> dict[str, float]:
    """Median, 90th percentile and mean wall time of ``fn`` in milliseconds."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples[k] = (time.perf_counter() - t0) * 1e3
    return {
        "median_ms": float(np.median(samples)),
        "p90_ms": float(np.percentile(samples, 90)),
        "mean_ms": float(samples.mean()),
        "repeats": int(repeats),
    }
