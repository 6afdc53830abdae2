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

With ``persist_s`` each region's one-step change is the smallest of its last ``persist_s``
seconds of one-step changes (:class:`Persist`): an event keeps changing its regions for seconds,
while ordinary seabed content flashing through one region of a coarse feature map (a coloured
patch entering at the frame's edge under EfficientNet-Lite0's 7 x 7 cells) changes it for one or
two steps. That burst is what differs between encoders in shape, not in scale (docs/eval.md,
"Why EfficientNet-Lite0 fails"); the running median cannot calibrate it away because it is rare.

The score is a prediction error like the others (the prediction being "this region looks as it
did a step ago"); in the ``region`` detector it is the compensated variant's error, which
the excess normalisation then divides by what the current ego-motion makes expected.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from dino_explorer.companion.tomlconfig import INTERNAL, rng

EPS = 1e-12


@dataclass(frozen=True)
class RegionParams:
    """The region score's parameters, and the config's ``[surprise.region]`` table as it is."""

    rows: int = field(default=3, metadata=rng(1, 64))
    cols: int = field(default=4, metadata=rng(1, 64))
    top: int = field(default=3, metadata=rng(1, 4096))  # regions averaged into the score (a quarter of 3 x 4)
    scale_s: float = field(default=30.0, metadata=rng(0.5, 3600.0))  # horizon of each region's running median
    slow_s: float = field(default=2.0, metadata=rng(0.0, 60.0))  # lag of the slow time scale, seconds (0: off)
    # the one-step change must last: each region's smallest one-step change of this span, seconds (0: off)
    persist_s: float = field(default=0.0, metadata=rng(0.0, 10.0))
    # the hybrid score's cosine weight (the paper's λ): [predictor] lam, set by the detector
    lam: float = field(default=0.5, metadata=INTERNAL)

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
        if not (math.isfinite(self.persist_s) and self.persist_s >= 0):
            raise ValueError(f"region persist_s must be a finite number >= 0, got {self.persist_s}")


def persist_steps(persist_s: float, rate_hz: float) -> int:
    """How many one-step changes :class:`Persist` takes the minimum of (at least 1: off)."""
    return max(1, round(persist_s * rate_hz))


class Persist:
    """Each region's smallest error over the last ``steps`` pushes (fewer at the start)."""

    def __init__(self, steps: int) -> None:
        self._rows: deque[np.ndarray] = deque(maxlen=max(1, steps))

    def push(self, err: np.ndarray) -> np.ndarray:
        self._rows.append(np.asarray(err, np.float64))
        if len(self._rows) == 1:
            return self._rows[0]
        out: np.ndarray = np.min(np.stack(self._rows), axis=0)
        return out

    def reset(self) -> None:
        self._rows.clear()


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
    return float(np.sort(region_ratios(errors, scale))[-min(top, np.size(errors)) :].mean())


def region_ratios(errors: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return np.asarray(errors, np.float64) / np.maximum(np.asarray(scale, np.float64), EPS)


def warp_grid(grid: np.ndarray, flow_norm: np.ndarray) -> np.ndarray:
    """Prediction of the next patch grid from ``grid`` ``(h, w, D)`` moved by the measured flow.

    ``flow_norm`` ``(H, W, 2)`` (any size) is the flow from the previous to the current frame in
    fractions of the image (``v_x / W``, ``v_y / H``). It is averaged onto the grid's cells; each
    cell of the prediction samples ``grid`` at ``p − flow(p)`` (bilinear, clamped at the border:
    seabed entering the view is predicted as the border's content, and its error is that region's
    usual error)."""
    if grid.ndim != 3:
        raise ValueError(f"patch grid must have shape (h, w, D), got {grid.shape}")
    if flow_norm.ndim != 3 or flow_norm.shape[2] != 2:
        raise ValueError(f"flow must have shape (H, W, 2), got {flow_norm.shape}")
    h, w, _ = grid.shape
    f = cv2.resize(flow_norm.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA).reshape(h, w, 2)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    x = np.clip(xs - f[..., 0] * w, 0.0, w - 1.0)
    y = np.clip(ys - f[..., 1] * h, 0.0, h - 1.0)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    ax, ay = (x - x0)[..., None], (y - y0)[..., None]
    g = grid.astype(np.float64)
    top = g[y0, x0] * (1 - ax) + g[y0, x1] * ax
    bot = g[y1, x0] * (1 - ax) + g[y1, x1] * ax
    out: np.ndarray = top * (1 - ay) + bot * ay
    return out


class _LagScore:
    """Region score of the change over ``lag`` steps, with its per-region running median."""

    def __init__(self, lag: int, horizon: int, top: int, lam: float, persist: int = 1) -> None:
        self.lag, self.top, self.lam = lag, top, lam
        self._hist: deque[np.ndarray] = deque(maxlen=horizon)
        self._persist = Persist(persist)
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # (errors, scale) of the last push

    def push(self, cur: np.ndarray, past: np.ndarray | None) -> float:
        if past is None or past.shape != cur.shape:
            self.last = None
            self._persist.reset()
            return 0.0
        err = self._persist.push(hybrid_rows(cur, past, self.lam))
        self._hist.append(err)
        scale = np.median(np.stack(self._hist), axis=0)
        self.last = (err, scale)
        return region_score(err, scale, self.top)


class RegionSurprise:
    """Streaming region scores ``(fast, slow)`` of successive patch grids; 0 until a grid one step
    (``slow_s`` seconds) back exists, and ``slow`` always 0 when ``slow_s`` is 0.

    After each :meth:`push`: ``means`` (the step's region means, ``(rows*cols, D)``), ``warped``
    (the region means of the previous patch grid moved by the step's flow, :func:`warp_grid`;
    ``None`` without a flow or a previous grid); :meth:`last_ratios` says which regions carried
    the scores (dino_explorer/companion/surprise/where.py ranks them)."""

    def __init__(self, rate_hz: float, params: RegionParams = RegionParams()) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.params = params
        horizon = max(1, round(params.scale_s * rate_hz))
        self.slow_lag = round(params.slow_s * rate_hz)
        self._fast = _LagScore(1, horizon, params.top, params.lam, persist_steps(params.persist_s, rate_hz))
        self._slow = _LagScore(max(1, self.slow_lag), horizon, params.top, params.lam)
        self._past: deque[np.ndarray] = deque(maxlen=max(1, self.slow_lag))
        self._prev_grid: np.ndarray | None = None
        self.means: np.ndarray | None = None
        self.warped: np.ndarray | None = None

    def push(self, patches: np.ndarray, flow_px: np.ndarray | None = None) -> tuple[float, float]:
        """Scores of this grid; ``flow_px`` (the step's flow in pixels of the image it was computed
        on, ``(H, W, 2)``) only feeds ``warped``."""
        p = self.params
        cur = region_means(patches, p.rows, p.cols)
        if not np.isfinite(cur).all():
            raise ValueError("patch grid has non-finite values")
        prev = self._past[-1] if self._past else None
        lagged = self._past[0] if self.slow_lag and len(self._past) == self.slow_lag else None
        fast = self._fast.push(cur, prev)
        slow = self._slow.push(cur, lagged) if self.slow_lag else 0.0
        self.warped = None
        if flow_px is not None and self._prev_grid is not None and self._prev_grid.shape == patches.shape:
            fh, fw = flow_px.shape[:2]
            norm = flow_px.astype(np.float32) / np.array([fw, fh], np.float32)
            if np.isfinite(norm).all():
                self.warped = region_means(warp_grid(self._prev_grid, norm), p.rows, p.cols)
        self._past.append(cur)
        self._prev_grid = patches
        self.means = cur
        return fast, slow

    def last_ratios(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Each region's ``error / scale`` of the last :meth:`push`, ``(fast, slow)`` (None: no
        value at that scale): the numbers :func:`region_score` ranked (dino_explorer/companion/surprise/where.py)."""
        out: list[np.ndarray | None] = []
        for lag, runs in ((self._fast, True), (self._slow, bool(self.slow_lag))):
            out.append(region_ratios(*lag.last) if runs and lag.last is not None else None)
        return out[0], out[1]
