"""One analysis step of the surprise pipeline, wiring the stages in the paper's order.

frame -> encoder (z_t, patch grid) ; (prev, frame) -> motion (m_t, affine) ; [m_t, telemetry] -> cue
comp predictor on [z, cue], naive predictor on z, Direct Δz -> S_t each ; patch grid -> region score
paper mode: S_comp -> streaming extractor -> triggers (confirmed one sample late)
excess mode: each error over its expected value (the compensated one: the region score's, or
S_comp with ``score = "pooled"``) -> the same extractor.

The naive predictor is the paper's uncompensated baseline: replay and the evaluation read it,
the daemon never publishes it, so ``[predictor] naive = "auto"`` runs it everywhere but in the
daemon; likewise the daemon does not step the compensated GRU where no trigger reads it.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from companion.config import Config
from companion.errors import UserError
from companion.perception.base import Encoder, Encoding, MotionEstimator, global_motion
from companion.perception.registry import build_encoder, build_motion
from companion.surprise.excess import AFFINE_DIMS, ExcessParams, ExcessScorer, flow_affine
from companion.surprise.extractor import ExtractorParams, StreamingExtractor, Trigger
from companion.surprise.params import excess_params, extractor_params, region_params
from companion.surprise.predictors import MOTION_DIMS, Predictor, build_predictors, naive_wanted
from companion.surprise.region import RegionParams, RegionSurprise
from companion.surprise.score import direct_surprise

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StepResult:
    index: int
    t_s: float
    z: np.ndarray
    m: np.ndarray
    cue: np.ndarray
    s_comp: float
    s_naive: float  # NaN when the naive predictor is off
    s_direct: float
    smoothed: float
    threshold: float
    triggers: tuple[Trigger, ...]
    naive_triggers: tuple[Trigger, ...]
    # the prediction errors (comp, naive, direct) before the excess normalisation -- in paper mode
    # the same numbers as s_comp, s_naive, s_direct; comp NaN where the GRU does not run
    # (``Engine.comp_runs``) -- and the region score (one-step, slow; NaN where it does not run)
    raw: tuple[float, float, float, float, float]
    affine: tuple[float, ...]  # the step's affine ego-motion (zeros at step 0)
    timings: dict[str, float] = field(default_factory=dict)


class Engine:
    def __init__(
        self,
        encoder: Encoder,
        motion: MotionEstimator,
        comp: Predictor,
        naive: Predictor | None,
        rate_hz: float,
        params: ExtractorParams = ExtractorParams(),
        lam: float = 0.5,
        excess: ExcessParams | None = None,
        region: RegionParams | None = None,
        all_columns: bool = True,
    ) -> None:
        if comp.d_latent != encoder.dim or (naive is not None and naive.d_latent != encoder.dim):
            raise UserError(
                f"predictor latent size ({comp.d_latent}/{naive.d_latent if naive else '-'}) does not "
                f"match encoder {encoder.name!r} dim {encoder.dim}"
            )
        if comp.d_cue < MOTION_DIMS:
            raise UserError(f"compensated predictor needs d_cue >= {MOTION_DIMS}, has {comp.d_cue}")
        self.encoder, self.motion = encoder, motion
        self.comp, self.naive = comp, naive
        self.rate_hz = rate_hz
        self.lam = lam
        self.telemetry_dims = comp.d_cue - MOTION_DIMS
        # the triggers read either the compensated GRU (paper mode, pooled score) or the region
        # score; the other runs only where all columns are wanted (a replay serves every mode)
        region_triggers = excess is not None and excess.score == "region"
        self.comp_runs = all_columns or not region_triggers
        self.region_runs = all_columns or region_triggers
        # excess mode: the extractors see each error over its expected value (None: the raw S_t)
        self.excess = ExcessScorer(rate_hz, excess, self.telemetry_dims) if excess is not None else None
        self.region = RegionSurprise(rate_hz, region if region is not None else RegionParams())
        self.extractor = StreamingExtractor(rate_hz, params)
        self.naive_extractor = StreamingExtractor(rate_hz, params)
        self._prev_frame: np.ndarray | None = None
        self._prev_z: np.ndarray | None = None
        self.n = 0

    @classmethod
    def from_config(
        cls, cfg: Config, telemetry_dims: int = 0, naive_default: bool = True, all_columns: bool = True
    ) -> Engine:
        """``naive_default``: whether ``[predictor] naive = "auto"`` runs the naive baseline;
        ``all_columns``: whether the stage no trigger reads still runs -- the compensated GRU under
        the region score, the region score otherwise (the daemon passes False: it would only be a
        replay column)."""
        encoder = build_encoder(cfg.models)
        motion = build_motion(cfg.models)
        comp, naive = build_predictors(cfg, encoder.dim, MOTION_DIMS + telemetry_dims, naive_wanted(cfg, naive_default))
        # The GRU is small: intra-op threads only add synchronisation (measured: 33 ms CPU per
        # online step on 1 thread vs 720 ms on 2 threads on a loaded 2-core box; the numpy GRU
        # 50 vs 181 ms with OpenBLAS's default threads, load 8). The runtime's GRU is numpy (BLAS);
        # torch's threads are set only where something (a torch checkpoint) imported it.
        threadpool_limits(cfg.predictor.torch_threads, user_api="blas")
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(cfg.predictor.torch_threads)
        return cls(
            encoder,
            motion,
            comp,
            naive,
            cfg.analysis.rate_hz,
            extractor_params(cfg),
            cfg.predictor.lam,
            excess_params(cfg),
            region_params(cfg),
            all_columns,
        )

    def encode(self, frame_rgb: np.ndarray) -> Encoding:
        """The encoder stage alone (stateless: another thread may run it a frame ahead)."""
        return self.encoder.encode(frame_rgb)

    def step(self, frame_rgb: np.ndarray, t_s: float, telemetry: np.ndarray | None = None) -> StepResult:
        """Process one analysis frame; ``telemetry`` (scaled rates) is zeros when None."""
        t0 = time.perf_counter()
        encoding = self.encode(frame_rgb)
        return self.step_encoded(frame_rgb, encoding, time.perf_counter() - t0, t_s, telemetry)

    def step_encoded(
        self,
        frame_rgb: np.ndarray,
        encoding: Encoding,
        encode_s: float,
        t_s: float,
        telemetry: np.ndarray | None = None,
    ) -> StepResult:
        """:meth:`step` on this frame's :meth:`encode` result, which took ``encode_s`` seconds."""
        tm: dict[str, float] = {"encoder": encode_s}
        z = encoding.pooled.astype(np.float32)
        t1 = time.perf_counter()
        if self._prev_frame is None:
            m = np.zeros(MOTION_DIMS, np.float32)
            affine = np.zeros(AFFINE_DIMS)
        else:
            flow = self.motion.flow(self._prev_frame, frame_rgb)
            m = global_motion(flow)
            # ~0.1 ms; computed in paper mode too, so that a replay's columns serve every mode
            affine = flow_affine(flow)
        t2 = time.perf_counter()
        tm["motion"] = t2 - t1
        tel = np.zeros(self.telemetry_dims, np.float32)
        if self.telemetry_dims and telemetry is not None:
            tel = np.asarray(telemetry, np.float32).reshape(self.telemetry_dims)
        cue = np.concatenate([m, tel])
        s_comp = self.comp.step(z, cue) if self.comp_runs else math.nan
        t3 = time.perf_counter()
        tm["predictor_comp"] = t3 - t2
        s_naive = math.nan
        if self.naive is not None:
            s_naive = self.naive.step(z, None)
            tm["predictor_naive"] = time.perf_counter() - t3
        t4 = time.perf_counter()
        s_direct = 0.0 if self._prev_z is None else direct_surprise(z, self._prev_z, self.lam)
        region = self.region.push(encoding.patches) if self.region_runs else (math.nan, math.nan)
        raw = (s_comp, s_naive, s_direct, *region)
        if self.excess is not None:
            s_comp, s_naive, s_direct = self.excess.push(affine, tel, s_comp, s_naive, s_direct, region)
        trig = tuple(self.extractor.push(s_comp, t_s))
        ntrig = tuple(self.naive_extractor.push(s_naive, t_s)) if self.naive is not None else ()
        tm["extractor"] = time.perf_counter() - t4
        res = StepResult(
            self.n,
            float(t_s),
            z,
            m,
            cue,
            s_comp,
            s_naive,
            s_direct,
            self.extractor.smoothed,
            self.extractor.threshold,
            trig,
            ntrig,
            raw,
            tuple(float(a) for a in affine),
            tm,
        )
        self._prev_frame = frame_rgb
        self._prev_z = z
        self.n += 1
        return res
