"""``pooled``: the compensated GRU's S_t (the paper's S_comp) over the error the current
ego-motion makes expected (:class:`dino_explorer.companion.surprise.excess.ExpectedSurprise` on ``g_t``)."""

from __future__ import annotations

from dino_explorer.companion.surprise.detectors.base import EXCESS_KEYS, GRU_KEYS, Detection, StepInputs
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.excess import ExpectedSurprise
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.params import excess_extractor


class PooledExcessDetector:
    name = "pooled"
    raw_names = ("comp",)
    reads = (*GRU_KEYS, "models.predictor_onnx", *EXCESS_KEYS)

    def __init__(self, stages: Stages) -> None:
        self._comp = stages.comp_surprise()
        self._features = stages.motion_features()
        self._expected = ExpectedSurprise(stages.motion_features_dims, stages.rate_hz, stages.excess())
        self.extractor: ExtractorParams = excess_extractor(stages.cfg)

    def step(self, x: StepInputs) -> Detection:
        s = self._comp(x)
        return Detection(score=self._expected.push(s, self._features(x)), raw={"comp": s})
