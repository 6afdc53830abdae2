"""``direct``: the Direct Δz baseline — the hybrid score between consecutive latents (a predictor
of no change). Raw in paper mode; in excess mode over its own robust running level."""

from __future__ import annotations

import numpy as np

from dino_explorer.companion.surprise.detectors.base import EXCESS_KEYS, PAPER_EXTRACTOR_KEYS, Detection, StepInputs
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.excess import ExpectedSurprise
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.params import extractor_params, is_excess
from dino_explorer.companion.surprise.score import direct_surprise

_NO_FEATURES = np.zeros(0)  # the intercept-only model's features


class DirectDetector:
    name = "direct"
    raw_names = ("direct",)

    def __init__(self, stages: Stages) -> None:
        self._lam = stages.cfg.predictor.lam
        self._prev: np.ndarray | None = None
        excess = is_excess(stages.cfg)
        self.reads: tuple[str, ...] = ("predictor.lam",) + (EXCESS_KEYS if excess else PAPER_EXTRACTOR_KEYS)
        self._level = ExpectedSurprise(0, stages.rate_hz, stages.excess()) if excess else None
        self.extractor: ExtractorParams = extractor_params(stages.cfg)

    def step(self, x: StepInputs) -> Detection:
        s = 0.0 if self._prev is None else direct_surprise(x.z, self._prev, self._lam)
        self._prev = x.z
        score = s if self._level is None else self._level.push(s, _NO_FEATURES)
        return Detection(score=score, raw={"direct": s})
