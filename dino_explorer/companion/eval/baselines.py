"""Trigger policies compared in the benchmark, as named trigger-time lists.

- the surprise variants of a replay (``s_comp``, ``s_naive``, ``s_direct`` in ``signals.csv``),
  all through the same causal extractor (:mod:`dino_explorer.companion.surprise.extractor`), swept over α;
- uniform periodic triggers (content-agnostic), swept over the period Δt;
- PySceneDetect's detectors (:mod:`dino_explorer.companion.eval.scenedetect_baseline`), swept over threshold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dino_explorer.companion.errors import UserError

# method -> (label in tables and plots, knob name)
METHODS: dict[str, tuple[str, str]] = {
    "comp": ("S_comp (DINO-Explorer)", "alpha"),
    "naive": ("S_uncomp (naive)", "alpha"),
    "direct": ("Direct diff (Δz)", "alpha"),
    "uniform": ("Uniform periodic", "period_s"),
    "adaptive": ("PySceneDetect Adaptive", "threshold"),
    "content": ("PySceneDetect Content", "threshold"),
}


UNIFORM_PHASES = 16  # a timer's score is the mean over this many evenly spaced phases of its first tick


@dataclass(frozen=True, order=True)
class Policy:
    """One trigger policy: a method at one value of its knob (a timer also at one phase, seconds)."""

    method: str
    value: float
    phase: float = 0.0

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
            return f"Δt={self.value:g} s" + (f", phase {self.phase:g} s" if self.phase else "")
        return f"threshold={self.value:g}"


def uniform_triggers(duration_s: float, period_s: float, phase_s: float = 0.0) -> list[float]:
    """Triggers at ``phase + k · Δt`` (``k = 0, 1, …``) in ``(0, duration_s)``: with phase 0 the
    first tick is at ``Δt``."""
    if period_s <= 0:
        raise UserError(f"uniform period must be > 0 s, got {period_s}")
    if not 0 <= phase_s < period_s:
        raise UserError(f"uniform phase must be in [0, period), got {phase_s} for period {period_s}")
    n = int(np.floor((duration_s - phase_s) / period_s - 1e-9)) + 1
    return [t for k in range(max(n, 0) + 1) if 0 < (t := float(phase_s + k * period_s)) < duration_s]


def uniform_phases(period_s: float, n: int = UNIFORM_PHASES) -> list[float]:
    """``n`` evenly spaced phases of the first tick, ``j · Δt / n``."""
    if n < 1:
        raise UserError(f"uniform phases must be >= 1, got {n}")
    return [j * period_s / n for j in range(n)]


def uniform_policies(
    duration_s: float, periods: Sequence[float], n_phases: int = UNIFORM_PHASES
) -> dict[Policy, list[float]]:
    """Every period at each of its ``n_phases`` phases (the bench averages a period's rows over them)."""
    return {
        Policy("uniform", float(p), ph): uniform_triggers(duration_s, p, ph)
        for p in periods
        for ph in uniform_phases(float(p), n_phases)
    }
