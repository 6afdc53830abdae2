"""Splitting a long video into chunks that replay in parallel: the detector's memory, the overlap
it needs, the plan of a video's chunks, and the sequential part of the merge (pure functions;
the I/O is in ``chunk_task``).

A chunk that owns the analysis samples ``[a, b)`` replays from sample ``a - overlap`` with a fresh
engine, and only its rows of ``[a, b)`` are kept. Of the default ``region`` detector's state
(docs/archive.md, "Chunking a long video"):

- the per-frame stages are stateless or one step deep: the encoder's latents and patch grid,
  the flow between consecutive frames and its affine fit, the region means;
- the region score keeps finite windows: each region's running median of its error over
  ``scale_s`` (``_LagScore``) and the grid ``slow_s`` back. From local step :attr:`Memory.exact_steps`
  on, a chunk's region channels equal the single pass's bit for bit;
- the expectation model (``RegionExcess``: recursive least squares with forgetting ``memory_s``,
  and the cruise median and motion maximum it reads) is not a window in practice: its covariance
  is capped at the prior's, so in directions the motion barely excites its weights remember far
  longer than ``memory_s`` (measured: a chunk started from the prior was still 1e-2 off after
  seven horizons). It costs microseconds a step, so the merge does not overlap it but runs it
  again over the whole video's merged region channels and affine motion (:func:`rescore`), as
  the engine does; the extractor (warm-up, window, refractory chain) likewise, through the same
  batch extractor as a single pass. The merged ``signals.csv`` is the single pass's.

The overlap is therefore the region windows plus one sample (the seam sample the merge compares):
``(scale_s + slow_s) · rate`` steps, 32 s at the defaults. The GRU detectors (``paper``,
``pooled``, a naive baseline) and the onset channels' reference carry the whole video's history:
those are not chunked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.signal_columns import AFFINE_COLUMNS, RAW_COLUMNS
from dino_explorer.companion.surprise.excess import MOTION_FEATURES, MotionFeatures, RegionExcess
from dino_explorer.companion.surprise.extractor import smooth, thresholds
from dino_explorer.companion.surprise.params import excess_extractor, excess_settings, onset_params
from dino_explorer.companion.surprise.predictor_stage import naive_wanted

# the region channels a chunk computes; the merge compares them at each seam (exactly equal when
# the overlap covers the windows)
CHANNEL_COLUMNS = (RAW_COLUMNS["region"], RAW_COLUMNS["region_slow"])


@dataclass(frozen=True)
class Memory:
    """How far back the ``region`` score's windows reach, in analysis steps."""

    rate_hz: float
    exact_steps: int  # from this local step on, a chunk's region channels are the single pass's

    @property
    def overlap_steps(self) -> int:
        """The windows and the seam sample before the chunk's span."""
        return self.exact_steps + 1

    @property
    def overlap_s(self) -> float:
        return self.overlap_steps / self.rate_hz


def unbounded_reason(cfg: Config) -> str | None:
    """Why this configuration's state cannot be warmed up by a finite overlap; None if it can."""
    detector = cfg.surprise.detector
    if detector != "region":
        return (
            f'[surprise] detector = "{detector}" steps a GRU whose state carries the whole video; '
            'chunking needs the "region" detector'
        )
    if naive_wanted(cfg, False):
        return '[predictor] naive = "on" steps the naive GRU (the whole video\'s history); set it to "auto"'
    if onset_params(cfg) is not None:
        return "[surprise.onset] channels are on: their reference state is not a finite window"
    return None


def detector_memory(cfg: Config) -> Memory:
    """The ``region`` detector's memory (a :class:`UserError` for one with unbounded state)."""
    reason = unbounded_reason(cfg)
    if reason is not None:
        raise UserError(f"cannot split videos into chunks: {reason}")
    rate = cfg.analysis.rate_hz
    r = cfg.surprise.region
    horizon = max(1, round(r.scale_s * rate))  # each region's running median (RegionSurprise)
    slow_lag = round(r.slow_s * rate)
    # the one-step errors start at step 1, so the median holds only real ones from step `horizon`;
    # the slow errors start at step `slow_lag`, full `horizon - 1` steps later
    exact = max(horizon, slow_lag + horizon - 1)
    return Memory(rate, exact)


def rescore(arr: np.ndarray, columns: tuple[str, ...], cfg: Config) -> np.ndarray:
    """``arr`` (a replay's rows, a whole video's) with ``s_comp``, ``smooth_comp`` and
    ``thr_comp`` computed again from its region channels and affine motion: the ``region``
    detector's expectation model (the engine's classes, step by step) and the extractor's
    smoothing and threshold (its batch functions, equal to the streaming ones)."""
    col = {c: k for k, c in enumerate(columns)}
    rate = cfg.analysis.rate_hz
    params = excess_settings(cfg)
    features = MotionFeatures(rate, params.cruise_s, 0)
    excess = RegionExcess(rate, params, MOTION_FEATURES)
    affine = arr[:, [col[c] for c in AFFINE_COLUMNS]]
    channels = arr[:, [col[c] for c in CHANNEL_COLUMNS]]
    none = np.zeros(0)
    score = np.array(
        [
            excess.push_channels((float(f), float(s)), features.push(a, none))
            for a, (f, s) in zip(affine, channels, strict=True)
        ]
    )
    out = arr.copy()
    out[:, col["s_comp"]] = score
    extractor = excess_extractor(cfg)
    sm = smooth(score, extractor.sigma)
    out[:, col["smooth_comp"]] = sm
    out[:, col["thr_comp"]] = thresholds(sm, extractor, rate)
    return out


@dataclass(frozen=True)
class ChunkSpec:
    """Chunk ``k`` of a video: it decodes from analysis sample ``start`` and owns ``[own, end)``;
    ``*_frame`` are those samples' frame indices (``end_frame`` None: to the video's end)."""

    k: int
    start: int
    own: int
    end: int
    start_frame: int
    own_frame: int
    end_frame: int | None

    @property
    def key(self) -> str:
        return f"chunk_{self.k:03d}_{self.own}_{self.end}"


def plan_chunks(frames: list[int], rate_hz: float, chunk_s: float, overlap_s: float) -> list[ChunkSpec]:
    """Chunks of ``chunk_s`` seconds of analysis samples (``frames``: each sample's frame index,
    as a single pass selects them), each starting ``overlap_s`` earlier (clamped at the start).
    A last piece shorter than half a chunk joins the one before."""
    if not (math.isfinite(chunk_s) and chunk_s > 0):
        raise UserError(f"chunk length must be > 0 s, got {chunk_s}")
    if not (math.isfinite(overlap_s) and overlap_s >= 0):
        raise UserError(f"chunk overlap must be >= 0 s, got {overlap_s}")
    n = len(frames)
    size = max(1, round(chunk_s * rate_hz))
    back = round(overlap_s * rate_hz)
    bounds = list(range(0, n, size))
    if len(bounds) > 1 and n - bounds[-1] < size / 2:
        bounds.pop()
    ends = [*bounds[1:], n]
    return [
        ChunkSpec(
            k,
            max(0, a - back),
            a,
            b,
            frames[max(0, a - back)],
            frames[a],
            frames[b] if b < n else None,
        )
        for k, (a, b) in enumerate(zip(bounds, ends, strict=True))
    ]
