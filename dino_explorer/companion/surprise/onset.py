"""Region channels for slow onsets and event ends (issue 20): a frozen reference and an offset rule.

The region score (:mod:`dino_explorer.companion.surprise.region`) compares each region with itself one step and
``slow_s`` seconds back. Two things escape it: a change that builds up over more than ``slow_s``
(a plume creeping in over 8 s, a light ramp, a habitat transition at low speed) changes little
within any 2 s; and the scene *returning* to its state before an event (a plume clearing) changes
as much as the onset did, so it fires a second, false trigger after the event.

Both are answered by a per-region **reference**: an exponential average of the region's means
over ``ref_s`` seconds that stops following the region (is *frozen*) while the region departs from
it by more than ``freeze`` times that region's usual departure, so that during an event it keeps
the state before the event. A region frozen for ``release_s`` seconds adopts its current state: a
lasting change (a new habitat) becomes the new normal instead of an endless event.

- **Reference channel**: the region score of the departure from the reference (each region's
  ``‖m − ref‖`` over its own running median, mean of the ``top`` largest). A slow onset moves away
  from the frozen reference step by step until it stands out; the return towards it lowers the
  score.
- **Offset rule** on the one-step and slow channels: a region's change counts with the weight
  ``clip(½ + ½ (‖m_t − ref‖ − ‖m_past − ref‖) / ‖m_t − m_past‖, 0, 1)``: 1 for a change straight
  away from the reference (an onset), 0 straight back towards it (an event's end), ½ sideways.
  By the triangle inequality the fraction lies in [−1, 1].

With ``predict = "flow"`` the one-step channel compares each region with its *prediction*: the
previous patch grid moved by the measured optical flow (:func:`dino_explorer.companion.surprise.region.warp_grid`),
the paper's action-conditioned prediction at region level, instead of the previous grid as it was.

Pure streaming arithmetic over region means; the engine feeds it the region score's means, an
offline benchmark the replay's ``regions.npy`` (the same numbers).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dino_explorer.companion.surprise.region import EPS, Persist, hybrid_rows, persist_steps, region_score
from dino_explorer.companion.tomlconfig import INTERNAL, rng

PREDICTS = ("still", "flow")


@dataclass(frozen=True)
class OnsetParams:
    """The onset channels' parameters, and the config's ``[surprise.onset]`` table as it is (the
    ``INTERNAL`` fields follow ``[surprise.region]`` and ``[predictor] lam``)."""

    # the reference's averaging time, seconds (0: no reference channel, no offset rule)
    ref_s: float = field(default=0.0, metadata=rng(0.0, 600.0))
    # a region's reference is frozen while its departure is >= this x its median
    freeze: float = field(default=3.0, metadata=rng(0.1, 1000.0))
    # a region frozen this long adopts its current state, seconds
    release_s: float = field(default=20.0, metadata=rng(0.0, 3600.0))
    gate: bool = True  # the offset rule on the one-step and slow channels (needs ref_s > 0)
    # the one-step channel's prediction: "still" (previous means) or "flow" (moved by the optical flow)
    predict: Literal["still", "flow"] = "still"
    scale_s: float = field(default=30.0, metadata=INTERNAL)  # horizon of each channel's per-region running median
    slow_s: float = field(default=2.0, metadata=INTERNAL)  # lag of the slow channel, seconds (0: off)
    persist_s: float = field(default=0.0, metadata=INTERNAL)  # the one-step channel's persistence (region.Persist)
    top: int = field(default=3, metadata=INTERNAL)
    lam: float = field(default=0.5, metadata=INTERNAL)  # the hybrid score's cosine weight (the paper's λ)

    def __post_init__(self) -> None:
        for name in ("ref_s", "release_s", "slow_s", "persist_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"onset {name} must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.freeze) and self.freeze > 0):
            raise ValueError(f"onset freeze must be a finite number > 0, got {self.freeze}")
        if not (math.isfinite(self.scale_s) and self.scale_s > 0):
            raise ValueError(f"onset scale_s must be a finite number > 0, got {self.scale_s}")
        if self.predict not in PREDICTS:
            raise ValueError(f"onset predict must be one of {', '.join(PREDICTS)}, got {self.predict!r}")
        if self.top < 1:
            raise ValueError(f"onset top must be >= 1, got {self.top}")


def row_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance of each row of ``a`` to the same row of ``b``."""
    d = a - b
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def offset_weight(cur: np.ndarray, past: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-region weight of the change ``past -> cur``: 1 away from ``ref``, 0 back towards it, ½ sideways."""
    step = row_dist(cur, past)
    toward = row_dist(cur, ref) - row_dist(past, ref)
    frac = np.divide(toward, step, out=np.zeros_like(step), where=step > EPS)
    out: np.ndarray = np.clip(0.5 + 0.5 * frac, 0.0, 1.0)
    return out


class _Median:
    """Per-region running median of an error over ``horizon`` steps."""

    def __init__(self, horizon: int) -> None:
        self._hist: deque[np.ndarray] = deque(maxlen=max(1, horizon))

    def push(self, err: np.ndarray) -> np.ndarray:
        self._hist.append(err)
        return np.median(np.stack(self._hist), axis=0)


class Reference:
    """The per-region reference state with its freeze and release (see the module doc)."""

    def __init__(self, rate_hz: float, params: OnsetParams) -> None:
        self.gain = 1.0 / max(1.0, params.ref_s * rate_hz)
        self.freeze = params.freeze
        self.release = max(1, round(params.release_s * rate_hz))
        self.state: np.ndarray | None = None
        self._frozen: np.ndarray | None = None  # steps each region has been frozen
        self._median = _Median(round(params.scale_s * rate_hz))

    def departure(self, cur: np.ndarray) -> np.ndarray:
        """Each region's distance from its reference over that distance's running median (before the update)."""
        if self.state is None or self.state.shape != cur.shape:
            self.state = cur.copy()
            self._frozen = np.zeros(len(cur), np.int64)
        dist = row_dist(cur, self.state)
        ratio: np.ndarray = dist / np.maximum(self._median.push(dist), EPS)
        return ratio

    def update(self, cur: np.ndarray, ratio: np.ndarray) -> None:
        assert self.state is not None and self._frozen is not None
        frozen = ratio >= self.freeze
        self._frozen = np.where(frozen, self._frozen + 1, 0)
        follow = ~frozen
        self.state[follow] += self.gain * (cur[follow] - self.state[follow])
        released = self._frozen >= self.release
        self.state[released] = cur[released]
        self._frozen[released] = 0


class RegionChannels:
    """Streaming channels ``(fast, slow, ref)`` from region means; ``ref`` NaN without a reference.

    ``push(cur, warped)``: ``cur`` the step's region means ``(R, D)``, ``warped`` the flow-warped
    previous grid's region means (or ``None``/NaN rows where no warp exists)."""

    def __init__(self, rate_hz: float, params: OnsetParams = OnsetParams()) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.params = params
        horizon = round(params.scale_s * rate_hz)
        self.slow_lag = round(params.slow_s * rate_hz)
        self._past: deque[np.ndarray] = deque(maxlen=max(1, self.slow_lag))
        self._m_fast, self._m_slow = _Median(horizon), _Median(horizon)
        self._persist = Persist(persist_steps(params.persist_s, rate_hz))
        self.reference = Reference(rate_hz, params) if params.ref_s > 0 else None

    def _score(self, err: np.ndarray, med: _Median) -> float:
        return region_score(err, med.push(err), self.params.top)

    def push(self, cur: np.ndarray, warped: np.ndarray | None = None) -> tuple[float, float, float]:
        p = self.params
        cur = np.asarray(cur, np.float64)
        if cur.ndim != 2 or not np.isfinite(cur).all():
            raise ValueError(f"region means must be a finite (R, D) array, got shape {cur.shape}")
        prev = self._past[-1] if self._past else None
        lagged = self._past[0] if self.slow_lag and len(self._past) == self.slow_lag else None
        ref = self.reference
        ratio = ref.departure(cur) if ref is not None else None
        ref_state = None if ref is None or ref.state is None else ref.state.copy()
        fast = slow = 0.0
        if prev is not None:
            pred = prev
            if p.predict == "flow" and warped is not None and np.isfinite(warped).all() and warped.shape == cur.shape:
                pred = np.asarray(warped, np.float64)
            err = hybrid_rows(cur, pred, p.lam)
            if ref_state is not None and p.gate:
                err = err * offset_weight(cur, prev, ref_state)
            fast = self._score(self._persist.push(err), self._m_fast)
        if lagged is not None:
            err = hybrid_rows(cur, lagged, p.lam)
            if ref_state is not None and p.gate:
                err = err * offset_weight(cur, lagged, ref_state)
            slow = self._score(err, self._m_slow)
        out_ref = math.nan
        if ref is not None and ratio is not None:
            out_ref = float(np.sort(ratio)[-min(p.top, ratio.size) :].mean()) if self._past else 0.0
            ref.update(cur, ratio)
        self._past.append(cur)
        return fast, slow, out_ref


def channel_series(regions: np.ndarray, rate_hz: float, params: OnsetParams = OnsetParams()) -> np.ndarray:
    """Batch form over a replay's ``regions.npy`` ``(N, 2, R, D)``: ``(N, 3)`` channels."""
    if regions.ndim != 4 or regions.shape[1] != 2:
        raise ValueError(f"regions must have shape (N, 2, R, D), got {regions.shape}")
    ch = RegionChannels(rate_hz, params)
    return np.array([ch.push(regions[i, 0], regions[i, 1]) for i in range(len(regions))]).reshape(-1, 3)
