"""Trigger policies compared in the benchmark, as named trigger-time lists.

- the surprise variants of a replay (``s_comp``, ``s_naive``, ``s_direct`` in ``signals.csv``),
  all through the same causal extractor (:mod:`companion.surprise.extractor`), swept over α;
- uniform periodic triggers (content-agnostic), swept over the period Δt;
- PySceneDetect's detectors (:mod:`companion.eval.scenedetect_baseline`), swept over threshold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.errors import UserError

# method -> (label in tables and plots, knob name)
METHODS: dict[str, tuple[str, str]] = {
    "comp": ("S_comp (DINO-Explorer)", "alpha"),
    "naive": ("S_uncomp (naive)", "alpha"),
    "direct": ("Direct diff (Δz)", "alpha"),
    "uniform": ("Uniform periodic", "period_s"),
    "adaptive": ("PySceneDetect Adaptive", "threshold"),
    "content": ("PySceneDetect Content", "threshold"),
}


@dataclass(frozen=True, order=True)
class Policy:
    """One trigger policy: a method at one value of its knob."""

    method: str
    value: float

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UserError(f"unknown method {self.method!r} (valid: {', '.join(METHODS)})")

    @property
    def label(self) -> str:
        return METHODS[self.method][0]

    @property
    def knob(self) -> str:
        return METHODS[self.method][1]

    @property
    def setting(self) -> str:
        if self.knob == "alpha":
            return f"α={self.value:g}"
        if self.knob == "period_s":
            return f"Δt={self.value:g} s"
        return f"threshold={self.value:g}"


def uniform_triggers(duration_s: float, period_s: float) -> list[float]:
    """Triggers at ``k · Δt`` for ``k = 1, 2, …`` while ``k · Δt < duration_s``."""
    if period_s <= 0:
        raise UserError(f"uniform period must be > 0 s, got {period_s}")
    n = int(np.floor(duration_s / period_s - 1e-9))
    return [float(k * period_s) for k in range(1, n + 1) if k * period_s < duration_s]


def uniform_policies(duration_s: float, periods: Sequence[float]) -> dict[Policy, list[float]]:
    return {Policy("uniform", float(p)): uniform_triggers(duration_s, p) for p in periods}
