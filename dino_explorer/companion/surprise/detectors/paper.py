"""``paper``: the paper's S_comp, exactly — the compensated GRU's hybrid prediction error on
``[z_t, m_t (, telemetry)]``, fed raw to the extractor with ``[extractor]`` as it is."""

from __future__ import annotations

from dino_explorer.companion.surprise.detectors.base import GRU_KEYS, PAPER_EXTRACTOR_KEYS, Detection, StepInputs
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.extractor import ExtractorParams


class PaperDetector:
    name = "paper"
    raw_names = ("comp",)
    reads = (*GRU_KEYS, "models.predictor_onnx", *PAPER_EXTRACTOR_KEYS)

    def __init__(self, stages: Stages) -> None:
        self._comp = stages.comp_surprise()
        self.extractor: ExtractorParams = stages.cfg.extractor

    def step(self, x: StepInputs) -> Detection:
        s = self._comp(x)
        return Detection(score=s, raw={"comp": s})
