"""``naive``: the paper's uncompensated baseline — a GRU that sees ``z`` alone. Its error is fed
raw to the extractor in paper mode and, in excess mode, over its own robust running level (no
motion model: the naive variant knows nothing of the vehicle's motion)."""

from __future__ import annotations

import numpy as np

from dino_explorer.companion.surprise.detectors.base import (
    EXCESS_KEYS,
    GRU_KEYS,
    PAPER_EXTRACTOR_KEYS,
    Detection,
    StepInputs,
)
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.excess import ExpectedSurprise
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.params import extractor_params, is_excess


class NaiveDetector:
    name = "naive"
    raw_names = ("naive",)

    def __init__(self, stages: Stages) -> None:
        self._predictor = stages.naive_predictor()
        excess = is_excess(stages.cfg)
        self.reads: tuple[str, ...] = (*GRU_KEYS, "models.predictor_onnx_naive") + (
            EXCESS_KEYS if excess else PAPER_EXTRACTOR_KEYS
        )
        self._level = ExpectedSurprise(0, stages.rate_hz, stages.excess()) if excess else None
        self.extractor: ExtractorParams = extractor_params(stages.cfg)

    def step(self, x: StepInputs) -> Detection:
        s = self._predictor.step(x.z, None)
        score = s if self._level is None else self._level.push(s, _NO_FEATURES)
        return Detection(score=score, raw={"naive": s})


_NO_FEATURES = np.zeros(0)  # the intercept-only model's features
