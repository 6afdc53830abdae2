"""The detector stage: what turns one analysis step into the score the extractor reads.

A :class:`Detector` is one way of scoring a step (the paper's S_comp, the excess of the region
score, a baseline); :mod:`dino_explorer.companion.surprise.detectors.registry` maps the config's names to the
classes, one per file. Each detector builds exactly the stages it reads. The stages two detectors
can share (the compensated GRU, the region score) come from one
:class:`~dino_explorer.companion.surprise.detectors.stages.Stages` per
engine, which builds each when the first detector asks for it and runs it once per analysis step
whoever asks, so a replay that runs
the paper baseline beside the pooled excess trains one compensated GRU, not two.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

import numpy as np

from dino_explorer.companion.surprise.extractor import ExtractorParams

T = TypeVar("T")


@dataclass(frozen=True)
class StepInputs:
    """What the engine's shared stages (encoder, motion) give every detector for one step."""

    index: int  # analysis step, 0-based
    t_s: float
    z: np.ndarray  # pooled latent z_t (D,)
    patches: np.ndarray  # the encoder's patch grid (H', W', D)
    cue: np.ndarray  # the compensated predictor's cue [m_t, telemetry]
    telemetry: np.ndarray  # the scaled ATTITUDE rates (zeros-length when the cue has none)
    affine: np.ndarray  # the step's affine ego-motion (6,), zeros at step 0
    flow: np.ndarray | None = None  # the step's flow field in pixels (H, W, 2); None at step 0


@dataclass(frozen=True)
class RawErrors:
    """The prediction errors of one step before any normalisation; NaN where no detector of the
    engine computes that one. ``comp``: the compensated GRU's S_t; ``naive``: the naive GRU's;
    ``direct``: Direct Δz; ``region`` / ``region_slow``: the region score at its two time scales."""

    comp: float = math.nan
    naive: float = math.nan
    direct: float = math.nan
    region: float = math.nan
    region_slow: float = math.nan

    @classmethod
    def merged(cls, parts: Mapping[str, float]) -> RawErrors:
        return cls(**parts)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


RAW_NAMES = tuple(f.name for f in dataclasses.fields(RawErrors))

# the config keys the GRU predictors read (dino_explorer/companion/surprise/predictor_stage.py)
GRU_KEYS = ("predictor.", "models.predictor_checkpoint")
EXCESS_KEYS = ("surprise.excess.",)
PAPER_EXTRACTOR_KEYS = ("extractor.tau_min", "extractor.refractory_sec")


@dataclass(frozen=True)
class Detection:
    """A detector's answer for one step: ``score`` (the extractor's input) and the raw errors it
    computed, named as the fields of :class:`RawErrors`."""

    score: float
    raw: Mapping[str, float] = field(default_factory=dict)


class Detector(Protocol):
    """``step(inputs) -> Detection``. ``name`` is its registry name, ``raw_names`` the
    :class:`RawErrors` fields its detections fill, ``extractor`` the parameters of the extractor
    that runs on its score (a ratio and a raw S_t need different floors), ``reads`` the config
    keys it reads (dotted; one ending in ``.`` stands for a whole table)."""

    @property
    def name(self) -> str: ...

    @property
    def reads(self) -> tuple[str, ...]: ...

    @property
    def raw_names(self) -> tuple[str, ...]: ...

    @property
    def extractor(self) -> ExtractorParams: ...

    def step(self, x: StepInputs) -> Detection: ...


class Shared(Generic[T]):
    """A stage run at most once per analysis step, whoever of the engine's detectors asks."""

    def __init__(self, run: Callable[[StepInputs], T]) -> None:
        self._run = run
        self._index = -1
        self._value: T | None = None

    def __call__(self, x: StepInputs) -> T:
        if x.index != self._index or self._value is None:
            self._value, self._index = self._run(x), x.index
        return self._value
