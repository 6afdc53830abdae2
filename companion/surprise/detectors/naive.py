"""``naive``: the paper's uncompensated baseline — a GRU that sees ``z`` alone. Its error is fed
raw to the extractor in paper mode and, in excess mode, over its own robust running level (no
motion model: the naive variant knows nothing of the vehicle's motion)."""

from __future__ import annotations

import numpy as np

from companion.surprise.detectors.base import Detection, StepInputs
from companion.surprise.detectors.stages import Stages
from companion.surprise.excess import ExpectedSurprise
from companion.surprise.extractor import ExtractorParams
from companion.surprise.params import extractor_params


class NaiveDetector:
    name = "naive"
    raw_names = ("naive",)

    def __init__(self, stages: Stages) -> None:
        self._predictor = stages.naive_predictor()
        excess = stages.cfg.surprise.mode == "excess"
        self._level = ExpectedSurprise(0, stages.rate_hz, stages.excess()) if excess else None
        self.extractor: ExtractorParams = extractor_params(stages.cfg)

    def step(self, x: StepInputs) -> Detection:
        s = self._predictor.step(x.z, None)
        score = s if self._level is None else self._level.push(s, _NO_FEATURES)
        return Detection(score=score, raw={"naive": s})


_NO_FEATURES = np.zeros(0)  # the intercept-only model's features
