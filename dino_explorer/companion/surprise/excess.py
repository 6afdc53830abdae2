"""Motion-aware normalisation: trigger on the surprise a predictor could not have expected.

The paper's extractor runs on the raw prediction error ``S_t``. Two things make that error a poor
trigger signal on its own: its scale is the encoder's (the paper's ``τ_min = 0.005`` is DINOv3's),
and part of it is unavoidable under ego-motion (new seabed enters the view, the texture rotates
under a yaw turn, the lamp pattern slides). Here each variant's error is divided by the error
*expected* for the current situation, learned online:

    y_t = log S_t ;  ŷ_t = w_{t-1} · [1, g_t] ;  excess r_t = exp(y_t − ŷ_t) = S_t / exp(ŷ_t)

``g_t`` are non-negative ego-motion magnitudes (how far the current flow field's translation,
divergence, curl and shear — and, on the vehicle, the ATTITUDE rates — are from their running
median, i.e. from steady cruise). The compensated variant's model sees ``g_t``; the naive one and
Direct Δz have only the intercept, a robust running geometric mean of their own error. ``w`` is
fitted by recursive least squares with exponential forgetting (``memory_s``) on Huber-clipped
residuals, so an event's large errors barely move the expectation, and the motion weights are
kept ≥ 0 (more self-motion never makes a smaller error expected). ``ŷ_t`` uses only the past and
the current motion: the signal stays causal and the streaming extractor's contract holds.

The ratio is unit-free, so one floor (``[surprise.excess] floor``) means "this many times the
expected surprise" for every encoder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from dino_explorer.companion.tomlconfig import INTERNAL, rng

AFFINE_DIMS = 6  # tx, ty, divergence, curl, two shears
MOTION_FEATURES = 4  # |Δtranslation|, |Δdivergence|, |Δcurl|, |Δshear|
LOG_FLOOR = 1e-12  # S_t below this (the first sample is exactly 0) carries no information
MAX_FEATURE = 100.0  # g_t beyond this (10x a whole frame per step) is clipped
FEATURE_GAIN = 10.0  # flow magnitudes are O(0.01) of the frame per step; O(0.1-1) is better conditioned


def affine_basis(h: int, w: int) -> np.ndarray:
    """Pseudo-inverse ``(3, h*w)`` of the affine design matrix ``[1, x, y]`` on an ``h × w`` grid of
    cell centres in coordinates normalised to [-0.5, 0.5]."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    xs = (xs + 0.5) / w - 0.5
    ys = (ys + 0.5) / h - 0.5
    a = np.stack([np.ones(h * w), xs.ravel(), ys.ravel()], axis=1)
    return np.linalg.pinv(a)


def affine_motion(flow_norm: np.ndarray, basis: np.ndarray | None = None) -> np.ndarray:
    """Least-squares affine fit of a flow field given in fractions of the image per step.

    ``flow_norm`` is ``(h, w, 2)`` with ``[..., 0] = v_x / W`` and ``[..., 1] = v_y / H``. Returns
    ``[t_x, t_y, div, curl, shear_1, shear_2]`` with ``v ≈ t + J p`` in normalised coordinates:
    ``div = J_xx + J_yy``, ``curl = J_yx − J_xy``, ``shear_1 = J_xx − J_yy``, ``shear_2 = J_xy + J_yx``.
    A pure translation gives only ``t``; a zoom only ``div``; a rotation about the centre ``curl``.
    """
    if flow_norm.ndim != 3 or flow_norm.shape[2] != 2:
        raise ValueError(f"flow must have shape (h, w, 2), got {flow_norm.shape}")
    h, w = flow_norm.shape[:2]
    b = affine_basis(h, w) if basis is None else basis
    cx = b @ flow_norm[..., 0].reshape(-1).astype(np.float64)
    cy = b @ flow_norm[..., 1].reshape(-1).astype(np.float64)
    return np.array([cx[0], cy[0], cx[1] + cy[2], cy[1] - cx[2], cx[1] - cy[2], cx[2] + cy[1]])


def motion_magnitudes(affine: np.ndarray, cruise: np.ndarray) -> np.ndarray:
    """``g_t``: how far the motion is from steady cruise, grouped into four magnitudes."""
    d = np.abs(np.asarray(affine, np.float64) - cruise)
    return FEATURE_GAIN * np.array([d[0] + d[1], d[2], d[3], d[4] + d[5]])


@dataclass(frozen=True)
class ExcessParams:
    """The excess normalisation's parameters, and the config's ``[surprise.excess]`` table as it is
    (the ranges are the loader's bounds; config/default.toml documents each key)."""

    memory_s: float = field(default=60.0, metadata=rng(1.0, 86400.0))  # forgetting horizon of the expectation
    cruise_s: float = field(default=30.0, metadata=rng(0.5, 3600.0))  # running-median horizon of "steady cruise"
    clip: float = field(default=1.0, metadata=rng(1e-6, 100.0))  # Huber clip of the log residual (a factor e)
    # prior precision of the weights: low, so that the first maneuvers of a dive already teach the
    # motion weights (docs/eval.md)
    ridge: float = field(default=1.0, metadata=rng(1e-6, 1e6))
    warmup: int = field(default=50, metadata=rng(0, 10**7))  # samples fitted unclipped: the intercept finds the scale
    # the extractor of the ratio: its threshold floor in units of the expected surprise (the
    # paper's [extractor] tau_min is in DINOv3's units) and its refractory interval, seconds (one
    # trigger per event rather than one per peak of its onset)
    floor: float = field(default=2.5, metadata=rng(0.0, 1e6))
    refractory_sec: float = field(default=5.0, metadata=rng(0.0, 86400.0))
    # set by the detector, not a key: the compensated variant's error, "region" (the region
    # score's two time scales, each with its own expectation; the larger excess counts) or
    # "pooled" (the compensated GRU's S_t); and the region score's slow lag, seconds (its
    # expectation sees the largest motion of that span), which is [surprise.region] slow_s
    score: str = field(default="region", metadata=INTERNAL)
    slow_s: float = field(default=2.0, metadata=INTERNAL)

    def __post_init__(self) -> None:
        for name in ("memory_s", "cruise_s", "clip", "ridge"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"excess {name} must be a finite number > 0, got {v}")
        if self.warmup < 0:
            raise ValueError(f"excess warmup must be >= 0, got {self.warmup}")
        if self.score not in ("region", "pooled"):
            raise ValueError(f"excess score must be 'region' or 'pooled', got {self.score!r}")
        if not (math.isfinite(self.slow_s) and self.slow_s >= 0):
            raise ValueError(f"excess slow_s must be a finite number >= 0, got {self.slow_s}")


class ExpectedSurprise:
    """Online robust log-linear model of the surprise expected given features ``g`` (may be empty)."""

    def __init__(self, n_features: int, rate_hz: float, params: ExcessParams = ExcessParams()) -> None:
        if rate_hz <= 0 or not math.isfinite(rate_hz):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.params = params
        self.n_features = n_features
        self.forget = 1.0 - 1.0 / max(2.0, params.memory_s * rate_hz)
        p = n_features + 1
        self.w = np.zeros(p)
        self.cov = np.eye(p) / params.ridge
        self._cov_cap = p / params.ridge  # trace of the prior covariance
        self.n = 0  # samples fitted

    def expected_log(self, g: np.ndarray) -> float:
        return float(self.w @ self._x(g))

    def _x(self, g: np.ndarray) -> np.ndarray:
        g = np.asarray(g, np.float64).reshape(-1)
        if g.shape != (self.n_features,):
            raise ValueError(f"expected {self.n_features} features, got {g.shape}")
        return np.concatenate([[1.0], g])

    def push(self, s: float, g: np.ndarray) -> float:
        """Excess ``S / E[S | g]`` of this sample (from the model *before* it sees the sample),
        then fit the sample. ``S <= LOG_FLOOR`` (no error at all) gives 0 and is not fitted."""
        if not math.isfinite(s) or s < 0:
            raise ValueError(f"surprise must be finite and >= 0, got {s}")
        x = self._x(g)
        if s <= LOG_FLOOR:
            return 0.0
        y = math.log(s)
        if self.n == 0:
            self.w[0] = y  # the encoder's scale: start the intercept at the first error
            self.n = 1
            return 1.0
        resid = y - float(self.w @ x)
        excess = math.exp(min(resid, 700.0))
        e = resid if self.n < self.params.warmup else min(max(resid, -self.params.clip), self.params.clip)
        px = self.cov @ x
        k = px / (self.forget + float(x @ px))
        self.w = self.w + k * e
        self.w[1:] = np.maximum(self.w[1:], 0.0)
        self.cov = (self.cov - np.outer(k, px)) / self.forget
        # forgetting inflates the covariance of directions the data do not excite (no maneuver
        # for an hour: x 1/forget per step, overflow within a long dive); keep it within the prior
        tr = float(np.trace(self.cov))
        if tr > self._cov_cap:
            self.cov *= self._cov_cap / tr
        self.n += 1
        return excess


class RowWindow:
    """The last ``size`` rows of ``dims`` values, in a ring written in place, for statistics that
    do not depend on the rows' order (median, max), without stacking a deque of arrays every
    step (docs/performance.md, "Why the code is as it is")."""

    def __init__(self, size: int, dims: int) -> None:
        self._rows = np.zeros((max(1, size), dims))
        self._n = 0  # rows pushed

    def push(self, row: np.ndarray) -> np.ndarray:
        """Add ``row``; return the rows held, this one included (a view, in ring order)."""
        if row.shape != self._rows.shape[1:]:
            raise ValueError(f"a row must have shape {self._rows.shape[1:]}, got {row.shape}")
        self._rows[self._n % len(self._rows)] = row
        self._n += 1
        return self._rows[: min(self._n, len(self._rows))]


class CruiseTracker:
    """Running median of the affine motion over ``cruise_s`` seconds: what steady flight looks like."""

    def __init__(self, rate_hz: float, cruise_s: float) -> None:
        self._hist = RowWindow(round(cruise_s * rate_hz), AFFINE_DIMS)

    def push(self, affine: np.ndarray) -> np.ndarray:
        """Add this step's affine motion; return ``g_t`` against the cruise including it."""
        a = np.asarray(affine, np.float64)
        cruise = np.median(self._hist.push(a), axis=0)
        return motion_magnitudes(a, cruise)


AFFINE_GRID_W = 32  # the flow is averaged onto at most this many columns before the fit


def flow_affine(flow_px: np.ndarray) -> np.ndarray:
    """Affine motion of a flow field in pixels of the image it was computed on (``(H, W, 2)``)."""
    if flow_px.ndim != 3 or flow_px.shape[2] != 2:
        raise ValueError(f"flow must have shape (H, W, 2), got {flow_px.shape}")
    h, w = flow_px.shape[:2]
    norm: np.ndarray = flow_px.astype(np.float32) / np.array([w, h], np.float32)
    gw = min(w, AFFINE_GRID_W)
    gh = max(1, round(h * gw / w))
    small = cv2.resize(norm, (gw, gh), interpolation=cv2.INTER_AREA) if (gw, gh) != (w, h) else norm
    return affine_motion(small, _basis(gh, gw))


_BASES: dict[tuple[int, int], np.ndarray] = {}


def _basis(h: int, w: int) -> np.ndarray:
    b = _BASES.get((h, w))
    if b is None:
        b = _BASES[(h, w)] = affine_basis(h, w)
    return b


class MotionFeatures:
    """``g_t`` of each step: the affine motion's departure from steady cruise (and, with
    ``telemetry_dims``, the absolute scaled ATTITUDE rates), sanitised and clipped."""

    def __init__(self, rate_hz: float, cruise_s: float, telemetry_dims: int = 0) -> None:
        self.telemetry_dims = telemetry_dims
        self.cruise = CruiseTracker(rate_hz, cruise_s)
        self.n_features = MOTION_FEATURES + telemetry_dims

    def push(self, affine: np.ndarray, telemetry: np.ndarray) -> np.ndarray:
        a = np.asarray(affine, np.float64)
        # a broken flow model (NaN, inf, absurd magnitudes) must not poison the expectation model:
        # such a step carries no motion information
        g = self.cruise.push(a if np.isfinite(a).all() else np.zeros(AFFINE_DIMS))
        if self.telemetry_dims:
            g = np.concatenate([g, np.abs(np.asarray(telemetry, np.float64).reshape(self.telemetry_dims))])
        return np.clip(np.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0), 0.0, MAX_FEATURE)


class RegionExcess:
    """The region score's excess over its channels ``(one-step, slow, ...)``: each channel has its
    own expectation, the one-step one against the current motion, every other against the largest
    motion of the last ``slow_s`` seconds (the span it compares over); a NaN channel is off; the
    largest excess counts."""

    def __init__(self, rate_hz: float, params: ExcessParams, n_features: int) -> None:
        self.rate_hz, self.params, self.n_features = rate_hz, params, n_features
        self.fast = ExpectedSurprise(n_features, rate_hz, params)
        self.slow = ExpectedSurprise(n_features, rate_hz, params)
        self._channels: list[ExpectedSurprise] = [self.fast, self.slow]
        self._recent = RowWindow(round(params.slow_s * rate_hz), n_features)

    def _channel(self, k: int) -> ExpectedSurprise:
        while len(self._channels) <= k:
            self._channels.append(ExpectedSurprise(self.n_features, self.rate_hz, self.params))
        return self._channels[k]

    def push(self, fast: float, slow: float, g: np.ndarray) -> float:
        return self.push_channels((fast, slow), g)

    def push_channels(self, channels: tuple[float, ...], g: np.ndarray) -> float:
        recent = np.max(self._recent.push(g), axis=0)
        return max(
            (self._channel(k).push(v, g if k == 0 else recent) for k, v in enumerate(channels) if not math.isnan(v)),
            default=0.0,
        )


class ExcessScorer:
    """The three variants' excess at once (the batch form :func:`excess_series` over a replay's
    columns): compensated (ego-motion magnitudes and telemetry rates as features; the region
    score's :class:`RegionExcess` with ``score = "region"``), naive and Direct Δz (intercept only)."""

    def __init__(self, rate_hz: float, params: ExcessParams = ExcessParams(), telemetry_dims: int = 0) -> None:
        self.telemetry_dims = telemetry_dims
        self.features = MotionFeatures(rate_hz, params.cruise_s, telemetry_dims)
        n_features = self.features.n_features
        self.region = RegionExcess(rate_hz, params, n_features) if params.score == "region" else None
        self.comp = ExpectedSurprise(n_features, rate_hz, params)
        self.naive = ExpectedSurprise(0, rate_hz, params)
        self.direct = ExpectedSurprise(0, rate_hz, params)
        self._none = np.zeros(0)

    def push(
        self,
        affine: np.ndarray,
        telemetry: np.ndarray,
        s_comp: float,
        s_naive: float,
        s_direct: float,
        region: tuple[float, ...] = (0.0, 0.0),
    ) -> tuple[float, float, float]:
        """Excess of each variant for one step; ``s_naive`` NaN (naive off) stays NaN; ``region``:
        the region score's channels, used in place of ``s_comp`` with ``score = "region"``."""
        g = self.features.push(affine, telemetry)
        r_naive = math.nan if math.isnan(s_naive) else self.naive.push(s_naive, self._none)
        if self.region is not None:
            r_comp = self.region.push_channels(region, g)
        else:
            r_comp = self.comp.push(s_comp, g)
        return r_comp, r_naive, self.direct.push(s_direct, self._none)


def excess_series(
    raw: dict[str, np.ndarray],
    affine: np.ndarray,
    rate_hz: float,
    params: ExcessParams = ExcessParams(),
    channels: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Batch form over a replay's columns: ``raw`` = {"comp", "direct"[, "naive"]} errors ``(N,)``
    and, for ``score = "region"``, {"region", "region_slow"} -- or ``channels`` ``(N, k)``, region
    channels computed offline (:mod:`dino_explorer.companion.surprise.onset`) in their place; ``affine``
    ``(N, 6)``; returns {"comp", "direct"[, "naive"]} as excess. Runs :class:`ExcessScorer` sample
    by sample, so it equals the engine's streaming values (no telemetry offline)."""
    n = len(raw["comp"])
    naive = raw.get("naive", np.full(n, np.nan))
    if channels is None:
        if params.score == "region" and not ("region" in raw and "region_slow" in raw):
            raise ValueError("score = 'region' needs the region score columns (a replay made before they existed?)")
        channels = np.stack([raw.get("region", np.zeros(n)), raw.get("region_slow", np.zeros(n))], axis=1)
    if channels.shape[0] != n:
        raise ValueError(f"{channels.shape[0]} region channel rows but {n} samples")
    sc = ExcessScorer(rate_hz, params)
    out = np.array(
        [
            sc.push(
                affine[i],
                np.zeros(0),
                float(raw["comp"][i]),
                float(naive[i]),
                float(raw["direct"][i]),
                tuple(float(v) for v in channels[i]),
            )
            for i in range(n)
        ]
    )
    res = {"comp": out[:, 0], "direct": out[:, 2]}
    if "naive" in raw:
        res["naive"] = out[:, 1]
    return res
