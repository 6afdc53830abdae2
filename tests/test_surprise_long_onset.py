"""Issue 20, item 5: a long-onset event (an 8 s ramp) on a short constructed dive, through the real
default detector and extractor: the trigger lies in the onset, and none follows the event's end.

The dive is a patch-grid stream (what the encoder gives the detector): 6 x 8 patches of 8-D
features, each patch noisy around its own state, steady cruise (no ego-motion). From ``T0`` one
region's patches move linearly over ``RAMP_S`` seconds to another state (a plume creeping in),
hold, and return over ``CLEAR_S`` seconds to where they were (the plume clearing). Every number
of the pipeline is the shipped default (``config_from_dict({})``): region score, excess
normalisation, the extractor with its warm-up, floor and refractory interval.
"""

from __future__ import annotations

import numpy as np
import pytest

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.surprise.detectors.base import StepInputs
from dino_explorer.companion.surprise.detectors.registry import build_detector
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.surprise.extractor import StreamingExtractor

RATE = 10.0
T0, RAMP_S, HOLD_S, CLEAR_S, AFTER_S = 45.0, 8.0, 4.0, 6.0, 20.0
END = T0 + RAMP_S + HOLD_S + CLEAR_S


def _dive(seed: int, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Times and patch grids ``(N, 6, 8, 8)``: the event covers the top-left region (2 x 2 patches
    of the default 3 x 4 region grid)."""
    rng = np.random.default_rng(seed)
    n = int((END + AFTER_S) * RATE)
    t = np.arange(n) / RATE
    state = rng.standard_normal((6, 8, 8))
    grids = state[None] + 0.05 * rng.standard_normal((n, 6, 8, 8))
    level = np.clip((t - T0) / RAMP_S, 0, 1) - np.clip((t - T0 - RAMP_S - HOLD_S) / CLEAR_S, 0, 1)
    target = rng.standard_normal(8)
    grids[:, :2, :2, :] += amplitude * level[:, None, None, None] * target
    return t, grids.astype(np.float32)


def _triggers(config: dict, t: np.ndarray, grids: np.ndarray) -> list[float]:
    cfg = config_from_dict(config, env={})
    stages = Stages(cfg, grids.shape[-1])
    det = build_detector(cfg.surprise.detector, stages)
    ex = StreamingExtractor(RATE, det.extractor)
    out: list[float] = []
    for i, (ti, g) in enumerate(zip(t, grids, strict=True)):
        x = StepInputs(
            index=i,
            t_s=float(ti),
            z=g.mean(axis=(0, 1)),
            patches=g,
            cue=np.zeros(2, np.float32),
            telemetry=np.zeros(0, np.float32),
            affine=np.zeros(6),
            flow=None,
        )
        out += [tr.t_s for tr in ex.push(det.step(x).score, float(ti))]
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_an_8_s_ramp_fires_in_its_onset_and_not_after_the_event(seed: int) -> None:
    t, grids = _dive(seed, amplitude=0.6)
    trig = _triggers({}, t, grids)
    assert trig, "the slow onset was missed"
    first = trig[0]
    assert T0 <= first <= T0 + RAMP_S, f"first trigger at {first:.1f} s, the onset is {T0}-{T0 + RAMP_S} s"
    assert not [x for x in trig if x < T0], "a trigger before the event (calm, steady cruise)"
    assert not [x for x in trig if x > END], f"a trigger after the event ended at {END} s: {trig}"


def test_the_same_dive_without_the_event_gives_no_trigger() -> None:
    """The control: the ramp is what fires, not the stream's noise."""
    t, grids = _dive(0, amplitude=0.0)
    assert _triggers({}, t, grids) == []
