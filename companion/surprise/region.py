"""Region-level surprise: a new thing that fills part of the view, not the whole of it.

The pooled state ``z_t`` is the mean over the patch grid, so an object that covers a sixth of the
frame moves it by a sixth of its own contrast, while a yaw turn that changes every patch a little
moves it as much. Here the patch grid is averaged onto a coarse grid of regions (3 × 4 by default),
each region's change ``S_t^r`` (the paper's hybrid score between consecutive region means, i.e.
Direct Δz per region) is divided by that region's own running median — so a region that always
changes (the lamp's hot spot, the far edge where new seabed enters) is not favoured — and the
mean of the ``top`` largest ratios is the frame's region score.

It is kept at two time scales: the change over one analysis step (an animal, a fish, a light
change: fast onsets) and over ``slow_s`` seconds (a habitat boundary or an object sliding in at
cruise speed changes each step little, but a lot within two seconds).

The score is a prediction error like the others (the prediction being "this region looks as it
did a step ago"); in ``[surprise] score = "region"`` it is the compensated variant's error, which
the excess normalisation then divides by what the current ego-motion makes expected.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

EPS = 1e-12


@dataclass(frozen=True)
class RegionParams:
    rows: int = 3
    cols: int = 4
    top: int = 3  # regions averaged into the score (a quarter of 3 x 4)
    scale_s: float = 30.0  # horizon of each region's running median
    slow_s: float = 2.0  # lag of the slow time scale, seconds (0: off)
    lam: float = 0.5  # the hybrid score's cosine weight (the paper's λ)

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"region grid must be at least 1 x 1, got {self.rows} x {self.cols}")
        if self.top < 1:
            raise ValueError(f"region_top must be >= 1, got {self.top}")
        if self.top > self.rows * self.cols:
            raise ValueError(f"region_top = {self.top} is more than the {self.rows} x {self.cols} regions")
        if not (math.isfinite(self.scale_s) and self.scale_s > 0):
            raise ValueError(f"region scale_s must be a finite number > 0, got {self.scale_s}")
        if not (math.isfinite(self.slow_s) and self.slow_s >= 0):
            raise ValueError(f"region slow_s must be a finite number >= 0, got {self.slow_s}")


def region_means(patches: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Mean feature of each of ``rows × cols`` regions of a ``(H', W', D)`` patch grid, ``(rows*cols, D)``.

    Regions split the grid as evenly as possible (``np.array_split``); a grid smaller than the
    region grid uses one region per patch along that axis."""
    if patches.ndim != 3:
        raise ValueError(f"patch grid must have shape (H, W, D), got {patches.shape}")
    h, w, _ = patches.shape
    p = patches.astype(np.float64)
    out = [
        blk.mean(axis=(0, 1))
        for band in np.array_split(p, min(rows, h), axis=0)
        for blk in np.array_split(band, min(cols, w), axis=1)
    ]
    return np.stack(out)


def hybrid_rows(a: np.ndarray, b: np.ndarray, lam: float) -> np.ndarray:
    """The paper's hybrid score row by row: ``||a - b||² + λ (1 − cos(a, b))``; cos of a zero row is 0."""
    d = a - b
    mse = np.einsum("ij,ij->i", d, d)
    denom = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    dots = np.einsum("ij,ij->i", a, b)
    cos = np.divide(dots, denom, out=np.zeros_like(dots), where=denom > EPS)
    return mse + lam * (1.0 - cos)


def region_score(errors: np.ndarray, scale: np.ndarray, top: int) -> float:
    """Mean of the ``top`` largest ``errors / scale`` (scales below EPS count as EPS)."""
    r = np.asarray(errors, np.float64) / np.maximum(np.asarray(scale, np.float64), EPS)
    k = min(top, r.size)
    return float(np.partition(r, r.size - k)[r.size - k :].mean())


class _LagScore:
    """Region score of the change over ``lag`` steps, with its per-region running median."""

    def __init__(self, lag: int, horizon: int, top: int, lam: float) -> None:
        self.lag, self.top, self.lam = lag, top, lam
        self._hist: deque[np.ndarray] = deque(maxlen=horizon)
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # (errors, scale) of the last push

    def push(self, cur: np.ndarray, past: np.ndarray | None) -> float:
        if past is None or past.shape != cur.shape:
            self.last = None
            return 0.0
        err = hybrid_rows(cur, past, self.lam)
        self._hist.append(err)
        self.last = (err, np.median(np.stack(self._hist), axis=0))
        return region_score(*self.last, self.top)


class RegionSurprise:
    """Streaming region scores ``(fast, slow)`` of successive patch grids; 0 until a grid one step
    (``slow_s`` seconds) back exists, and ``slow`` always 0 when ``slow_s`` is 0."""

    def __init__(self, rate_hz: float, params: RegionParams = RegionParams()) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.params = params
        horizon = max(1, round(params.scale_s * rate_hz))
        self.slow_lag = round(params.slow_s * rate_hz)
        self._fast = _LagScore(1, horizon, params.top, params.lam)
        self._slow = _LagScore(max(1, self.slow_lag), horizon, params.top, params.lam)
        self._past: deque[np.ndarray] = deque(maxlen=max(1, self.slow_lag))

    def push(self, patches: np.ndarray) -> tuple[float, float]:
        p = self.params
        cur = region_means(patches, p.rows, p.cols)
        if not np.isfinite(cur).all():
            raise ValueError("patch grid has non-finite values")
        prev = self._past[-1] if self._past else None
        lagged = self._past[0] if self.slow_lag and len(self._past) == self.slow_lag else None
        fast = self._fast.push(cur, prev)
        slow = self._slow.push(cur, lagged) if self.slow_lag else 0.0
        self._past.append(cur)
        return fast, slow

    def last_ratios(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Each region's ``error / scale`` of the last :meth:`push`, ``(fast, slow)`` (None: no
        value at that scale): the numbers :func:`region_score` ranked (companion/surprise/where.py)."""
        out: list[np.ndarray | None] = []
        for lag, runs in ((self._fast, True), (self._slow, bool(self.slow_lag))):
            out.append(lag.last[0] / np.maximum(lag.last[1], EPS) if runs and lag.last is not None else None)
        return out[0], out[1]
