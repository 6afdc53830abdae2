"""Latency statistics and peak memory, as pure functions / frozen dataclasses."""

from __future__ import annotations

import math
import resource
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LatencyStats:
    """Latency of one stage over ``n`` samples, in milliseconds (p95: linear interpolation)."""

    n: int
    mean_ms: float
    median_ms: float
    p95_ms: float
    max_ms: float

    @property
    def finite(self) -> bool:
        return self.n > 0 and all(math.isfinite(v) for v in (self.mean_ms, self.median_ms, self.p95_ms, self.max_ms))


def summarize(seconds: Sequence[float]) -> LatencyStats:
    """Stats of durations given in seconds; an empty input gives ``n = 0`` and NaNs."""
    x = np.asarray(seconds, dtype=np.float64) * 1e3
    if x.size == 0:
        nan = float("nan")
        return LatencyStats(0, nan, nan, nan, nan)
    return LatencyStats(int(x.size), float(x.mean()), float(np.median(x)), float(np.percentile(x, 95)), float(x.max()))


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB (``ru_maxrss``)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024.0  # bytes on macOS, KiB on Linux
