"""Causal event extractor (paper, "Downstream Event Extraction"; docs/design.md, "Extractor, exactly").

Three steps over the surprise signal ``S``:

1. one-sided Gaussian smoothing ``S̄_t = Σ_{k=0}^{min(t,K)} w_k S_{t-k} / Σ w_k`` with
   ``K = max(1, round(3σ))`` and ``w_k = exp(-k²/2σ²)``, normalised over the samples that exist;
2. a trailing window ``Ω_t = {i : max(T_warmup+1, t-W_samp) <= i <= t}`` (1-based), with
   population mean/std and threshold ``τ_t = max(μ_t + α s_t, τ_min)``;
3. a peak at ``t`` when ``t > T_warmup``, ``S̄_{t-1} < S̄_t >= S̄_{t+1}`` and ``S̄_t > τ_t``;
   accepted peaks are filtered in time order with a refractory interval ``R`` seconds: a peak
   less than ``R`` after the last *accepted* one is dropped.

Indices here are 0-based (``s = t - 1``), so ``Ω`` becomes ``max(T_warmup, s - W_samp) <= j <= s``
and the warm-up condition ``s >= T_warmup``. A peak at ``s`` needs ``S̄_{s+1}``: the streaming
extractor confirms it one sample late and the trigger carries the index/time of ``s``.
Rounding is half-up (``⌊x + 0.5⌋``), as the paper's ``⌊·⌉``.

Both :func:`extract` (batch) and :class:`StreamingExtractor` go through the same pure helpers
(:func:`smooth_at`, :func:`window_bounds`, :func:`threshold_from`), so they agree bit for bit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from dino_explorer.companion.tomlconfig import rng


@dataclass(frozen=True)
class ExtractorParams:
    """The extractor's parameters, and the config's ``[extractor]`` section as it is (the ranges
    are the loader's bounds, dino_explorer/companion/config.py; config/default.toml documents each key)."""

    sigma: float = field(default=2.0, metadata=rng(0.01, 1000.0))
    window_sec: float = field(default=10.0, metadata=rng(0.01, 86400.0))
    alpha: float = field(default=2.5, metadata=rng(-100.0, 100.0))
    tau_min: float = field(default=0.005, metadata=rng(0.0, None))
    warmup: int = field(default=200, metadata=rng(0, 10**7))
    refractory_sec: float = field(default=0.5, metadata=rng(0.0, 86400.0))

    def __post_init__(self) -> None:
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise ValueError(f"extractor sigma must be > 0, got {self.sigma}")
        if not (self.window_sec > 0 and math.isfinite(self.window_sec)):
            raise ValueError(f"extractor window_sec must be > 0, got {self.window_sec}")
        if not math.isfinite(self.alpha):
            raise ValueError(f"extractor alpha must be finite, got {self.alpha}")
        if not math.isfinite(self.tau_min):
            raise ValueError(f"extractor tau_min must be finite, got {self.tau_min}")
        if self.warmup < 0 or int(self.warmup) != self.warmup:
            raise ValueError(f"extractor warmup must be an integer >= 0, got {self.warmup}")
        if not (self.refractory_sec >= 0 and math.isfinite(self.refractory_sec)):
            raise ValueError(f"extractor refractory_sec must be >= 0, got {self.refractory_sec}")


@dataclass(frozen=True)
class Trigger:
    """One accepted peak: sample index (0-based), its time, smoothed score, raw score, τ."""

    index: int
    t_s: float
    score: float
    raw: float
    threshold: float

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def round_half_up(x: float) -> int:
    return int(math.floor(x + 0.5))


def kernel(sigma: float) -> np.ndarray:
    """Weights ``w_0 .. w_K`` of the one-sided Gaussian (unnormalised)."""
    k_max = max(1, round_half_up(3.0 * sigma))
    k = np.arange(k_max + 1, dtype=np.float64)
    return np.exp(-(k**2) / (2.0 * sigma**2))


def window_samples(window_sec: float, rate_hz: float) -> int:
    return round_half_up(window_sec * rate_hz)


def smooth_at(recent: np.ndarray, weights: np.ndarray) -> float:
    """``S̄`` of the newest sample given ``recent`` = raw samples oldest..newest (≤ K+1 of them)."""
    n = min(len(recent), len(weights))
    w = weights[:n]
    vals = recent[len(recent) - n :][::-1]  # newest first: k = 0, 1, ...
    return float(np.dot(w, vals) / w.sum())


def window_bounds(s: int, warmup: int, w_samp: int) -> tuple[int, int]:
    """0-based inclusive bounds of ``Ω`` for sample ``s``."""
    return max(warmup, s - w_samp), s


def threshold_from(window: np.ndarray, alpha: float, tau_min: float) -> float:
    mu = float(np.mean(window))
    sd = float(np.std(window))  # population std (ddof = 0)
    return max(mu + alpha * sd, tau_min)


def is_peak(prev: float, cur: float, nxt: float, tau: float) -> bool:
    return prev < cur >= nxt and cur > tau


def smooth(scores: np.ndarray, sigma: float) -> np.ndarray:
    """Causal smoothing of a whole array (same arithmetic as the streaming path)."""
    x = np.asarray(scores, dtype=np.float64)
    w = kernel(sigma)
    k = len(w) - 1
    return np.array([smooth_at(x[max(0, i - k) : i + 1], w) for i in range(len(x))])


def thresholds(smoothed: np.ndarray, params: ExtractorParams, rate_hz: float) -> np.ndarray:
    """``τ`` for every sample; NaN during warm-up (where ``Ω`` is empty)."""
    w_samp = window_samples(params.window_sec, rate_hz)
    out = np.full(len(smoothed), np.nan)
    for s in range(int(params.warmup), len(smoothed)):
        lo, hi = window_bounds(s, int(params.warmup), w_samp)
        out[s] = threshold_from(smoothed[lo : hi + 1], params.alpha, params.tau_min)
    return out


def _times(n: int, rate_hz: float, times: np.ndarray | None) -> np.ndarray:
    if times is None:
        return np.arange(n, dtype=np.float64) / rate_hz
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (n,):
        raise ValueError(f"times must have shape ({n},), got {t.shape}")
    return t


def extract(
    scores: np.ndarray,
    rate_hz: float,
    params: ExtractorParams = ExtractorParams(),
    times: np.ndarray | None = None,
) -> list[Trigger]:
    """Batch extraction over a whole signal. ``times`` default to ``index / rate_hz``."""
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    raw = np.asarray(scores, dtype=np.float64)
    if raw.ndim != 1:
        raise ValueError(f"scores must be 1-D, got shape {raw.shape}")
    if not np.all(np.isfinite(raw)):
        bad = int(np.flatnonzero(~np.isfinite(raw))[0])
        raise ValueError(f"scores must be finite; sample {bad} is {raw[bad]}")
    t = _times(len(raw), rate_hz, times)
    sm = smooth(raw, params.sigma)
    tau = thresholds(sm, params, rate_hz)
    return _select(raw, sm, tau, t, params)


def extract_from_smoothed(
    raw: np.ndarray, smoothed: np.ndarray, rate_hz: float, params: ExtractorParams, times: np.ndarray
) -> list[Trigger]:
    """Batch extraction reusing a precomputed smoothing (for α sweeps)."""
    tau = thresholds(smoothed, params, rate_hz)
    return _select(np.asarray(raw, np.float64), smoothed, tau, times, params)


def _select(raw: np.ndarray, sm: np.ndarray, tau: np.ndarray, t: np.ndarray, params: ExtractorParams) -> list[Trigger]:
    out: list[Trigger] = []
    last_t: float | None = None
    for s in range(max(1, int(params.warmup)), len(sm) - 1):
        if not is_peak(sm[s - 1], sm[s], sm[s + 1], tau[s]):
            continue
        if last_t is not None and t[s] - last_t < params.refractory_sec:
            continue
        out.append(Trigger(s, float(t[s]), float(sm[s]), float(raw[s]), float(tau[s])))
        last_t = float(t[s])
    return out


class StreamingExtractor:
    """Sample-by-sample extractor for the daemon; identical triggers to :func:`extract`."""

    def __init__(self, rate_hz: float, params: ExtractorParams = ExtractorParams()) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.params = params
        self.rate_hz = rate_hz
        self._w = kernel(params.sigma)
        self._w_samp = window_samples(params.window_sec, rate_hz)
        self._raw: deque[float] = deque(maxlen=len(self._w))
        self._sm: deque[float] = deque(maxlen=self._w_samp + 1)
        self._pending: tuple[int, float, float, float, float] | None = None  # s, t, sm, raw, tau
        self._prev_sm: float | None = None
        self._pending_prev: float = float("nan")
        self._last_accepted_t: float | None = None
        self.n = 0
        self.smoothed: float = float("nan")
        self.threshold: float = float("nan")

    def push(self, score: float, t_s: float | None = None) -> list[Trigger]:
        """Add sample ``S_n``; return the trigger confirmed for sample ``n - 1``, if any."""
        if not math.isfinite(score):
            raise ValueError(f"surprise score must be finite, got {score}")
        s = self.n
        t = s / self.rate_hz if t_s is None else float(t_s)
        self._raw.append(float(score))
        sm = smooth_at(np.fromiter(self._raw, dtype=np.float64), self._w)
        self._sm.append(sm)
        p = self.params
        tau = float("nan")
        if s >= p.warmup:
            lo, hi = window_bounds(s, int(p.warmup), self._w_samp)
            window = np.fromiter(self._sm, dtype=np.float64)[-(hi - lo + 1) :]
            tau = threshold_from(window, p.alpha, p.tau_min)
        out: list[Trigger] = []
        if self._pending is not None:
            ps, pt, psm, praw, ptau = self._pending
            if is_peak(self._pending_prev, psm, sm, ptau):
                if self._last_accepted_t is None or pt - self._last_accepted_t >= p.refractory_sec:
                    out.append(Trigger(ps, pt, psm, praw, ptau))
                    self._last_accepted_t = pt
        # sample s becomes the candidate; it needs a predecessor and to be past warm-up
        if s >= max(1, p.warmup):
            self._pending = (s, t, sm, float(score), tau)
            assert self._prev_sm is not None
            self._pending_prev = self._prev_sm
        else:
            self._pending = None
        self._prev_sm = sm
        self.smoothed = sm
        self.threshold = tau
        self.n += 1
        return out
