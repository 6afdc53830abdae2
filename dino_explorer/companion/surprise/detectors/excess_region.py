"""``region`` (the default): the region score's excess over what the current ego-motion makes
expected (:mod:`dino_explorer.companion.surprise.region`,
:class:`dino_explorer.companion.surprise.excess.RegionExcess`), with
the onset channels of :mod:`dino_explorer.companion.surprise.onset` where ``[surprise.onset]`` turns them on."""

from __future__ import annotations

from dino_explorer.companion.surprise.detectors.base import EXCESS_KEYS, Detection, StepInputs
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.excess import RegionExcess
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.params import excess_extractor


class RegionExcessDetector:
    name = "region"
    raw_names = ("region", "region_slow")
    reads = ("surprise.region.", "surprise.onset.", "predictor.lam", *EXCESS_KEYS)

    def __init__(self, stages: Stages) -> None:
        self._region = stages.region_channels()
        self._features = stages.motion_features()
        self._excess = RegionExcess(stages.rate_hz, stages.excess(), stages.motion_features_dims)
        self.extractor: ExtractorParams = excess_extractor(stages.cfg)

    def step(self, x: StepInputs) -> Detection:
        channels = self._region(x)
        score = self._excess.push_channels(channels, self._features(x))
        return Detection(score=score, raw={"region": channels[0], "region_slow": channels[1]})
