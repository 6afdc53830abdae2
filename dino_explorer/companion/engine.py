"""One analysis step of the surprise pipeline, wiring the stages in the paper's order.

frame -> encoder (z_t, patch grid) ; (prev, frame) -> motion (m_t, affine) ; [m_t, telemetry] -> cue
-> the configured detector (``[surprise]``: the paper's S_comp, or the excess of the region score
or of S_comp) -> streaming extractor -> triggers (confirmed one sample late)
-> each baseline detector the caller asked for (a replay's naive, Direct Δz, paper columns).

The detectors (:mod:`dino_explorer.companion.surprise.detectors`) build only the stages they read: the daemon's
default engine runs no GRU at all; a replay that asks for the paper baseline runs the compensated
GRU once, however many detectors read it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dino_explorer.companion.config import Config
from dino_explorer.companion.perception.base import Encoder, Encoding, MotionEstimator, global_motion
from dino_explorer.companion.perception.registry import build_encoder, build_motion
from dino_explorer.companion.surprise.detectors.base import Detector, RawErrors, StepInputs
from dino_explorer.companion.surprise.detectors.registry import build_detectors, warn_unread
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.excess import AFFINE_DIMS, flow_affine
from dino_explorer.companion.surprise.extractor import StreamingExtractor, Trigger
from dino_explorer.companion.surprise.params import extractor_params
from dino_explorer.companion.surprise.predictor_stage import MOTION_DIMS, naive_wanted
from dino_explorer.companion.surprise.where import Where, where_of

log = logging.getLogger(__name__)

__all__ = ["Engine", "StepResult", "extractor_params"]


@dataclass(frozen=True)
class StepResult:
    index: int
    t_s: float
    z: np.ndarray
    m: np.ndarray
    cue: np.ndarray
    affine: np.ndarray  # the step's affine ego-motion (6,), zeros at step 0
    score: float  # the configured detector's score: the extractor's input, the SURPRISE value
    smoothed: float
    threshold: float
    triggers: tuple[Trigger, ...]
    raw: RawErrors  # the prediction errors the engine's detectors computed (NaN: none did)
    baselines: Mapping[str, float] = field(default_factory=dict)  # each baseline detector's score
    timings: dict[str, float] = field(default_factory=dict)
    # the region means and the flow-warped previous grid's (Stages.region_means), for offline scoring
    regions: np.ndarray | None = None
    where: Where | None = None  # the regions that carried the region score (None where it does not run)

    @property
    def s_comp(self) -> float:
        return self.score

    @property
    def s_naive(self) -> float:
        """The naive baseline's score; NaN when it was not asked for."""
        return self.baselines.get("naive", math.nan)

    @property
    def s_direct(self) -> float:
        return self.baselines.get("direct", math.nan)


class Engine:
    def __init__(
        self,
        encoder: Encoder,
        motion: MotionEstimator,
        detector: Detector,
        baselines: Mapping[str, Detector],
        rate_hz: float,
        telemetry_dims: int = 0,
        stages: Stages | None = None,
    ) -> None:
        self.encoder, self.motion = encoder, motion
        self.stages = stages  # the shared stages the detectors were built from (for benchmarks)
        self.detector = detector
        self.baselines = dict(baselines)
        self.rate_hz = rate_hz
        self.telemetry_dims = telemetry_dims
        self.extractor = StreamingExtractor(rate_hz, detector.extractor)
        self._prev_frame: np.ndarray | None = None
        self.n = 0

    @classmethod
    def from_config(cls, cfg: Config, telemetry_dims: int = 0, baselines: Sequence[str] = ()) -> Engine:
        """The configured detector plus the ``baselines`` named (registry names: ``naive``,
        ``direct``, ``paper``, ...). ``[predictor] naive = "on"`` / ``"off"`` adds / removes the
        naive baseline whatever the caller asked."""
        encoder = build_encoder(cfg.models)
        motion = build_motion(cfg.models)
        names = list(dict.fromkeys(baselines))
        want_naive = naive_wanted(cfg, "naive" in names)
        if want_naive and "naive" not in names:
            names.insert(0, "naive")
        elif not want_naive and "naive" in names:
            names.remove("naive")
        stages = Stages(cfg, encoder.dim, telemetry_dims)
        detector, others = build_detectors(cfg, stages, names)
        warn_unread(cfg, [detector, *others.values()])
        return cls(encoder, motion, detector, others, cfg.analysis.rate_hz, telemetry_dims, stages)

    @property
    def detectors(self) -> dict[str, Detector]:
        """Every detector this engine steps: ``"comp"`` (the configured one) and the baselines."""
        return {"comp": self.detector, **self.baselines}

    @property
    def raw_names(self) -> frozenset[str]:
        """The :class:`RawErrors` fields this engine computes."""
        return frozenset(n for d in self.detectors.values() for n in d.raw_names)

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
        flow = None
        if self._prev_frame is None:
            m = np.zeros(MOTION_DIMS, np.float32)
            affine = np.zeros(AFFINE_DIMS)
        else:
            flow = self.motion.flow(self._prev_frame, frame_rgb)
            m = global_motion(flow)
            affine = flow_affine(flow)
        tm["motion"] = time.perf_counter() - t1
        tel = np.zeros(self.telemetry_dims, np.float32)
        if self.telemetry_dims and telemetry is not None:
            tel = np.asarray(telemetry, np.float32).reshape(self.telemetry_dims)
        cue = np.concatenate([m, tel])
        x = StepInputs(
            index=self.n,
            t_s=float(t_s),
            z=z,
            patches=encoding.patches,
            cue=cue,
            telemetry=tel,
            affine=affine,
            flow=flow,
        )
        raw: dict[str, float] = {}
        scores: dict[str, float] = {}
        for name, det in self.detectors.items():
            t2 = time.perf_counter()
            d = det.step(x)
            tm[f"detector_{det.name}"] = time.perf_counter() - t2
            scores[name] = d.score
            raw.update(d.raw)
        t3 = time.perf_counter()
        score = scores.pop("comp")
        trig = tuple(self.extractor.push(score, t_s))
        tm["extractor"] = time.perf_counter() - t3
        res = StepResult(
            index=self.n,
            t_s=float(t_s),
            z=z,
            m=m,
            cue=cue,
            affine=affine,
            score=score,
            smoothed=self.extractor.smoothed,
            threshold=self.extractor.threshold,
            triggers=trig,
            raw=RawErrors.merged(raw),
            baselines=scores,
            timings=tm,
            regions=self.stages.region_means() if self.stages is not None else None,
            where=self._where(encoding.patches.shape),
        )
        self._prev_frame = frame_rgb
        self.n += 1
        return res

    def _where(self, grid_shape: tuple[int, ...]) -> Where | None:
        """The regions that carried this step's region score; None where no detector runs it."""
        region = self.stages.region if self.stages is not None else None
        if region is None:
            return None
        p = region.params
        return where_of(region.last_ratios(), (grid_shape[0], grid_shape[1]), p.rows, p.cols, p.top)
