"""The region score's persistence (``[surprise.region] persist_s``, dino_explorer/companion/surprise/region.py):
hand-computed minima, and the online region score equal to the offline channels with it on."""

from __future__ import annotations

import numpy as np
import pytest

from dino_explorer.companion.surprise.onset import OnsetParams, RegionChannels
from dino_explorer.companion.surprise.region import Persist, RegionParams, RegionSurprise, persist_steps

RATE = 10.0


def test_persist_is_the_running_minimum_of_the_last_steps() -> None:
    p = Persist(3)
    rows = [[5.0, 1.0], [1.0, 2.0], [9.0, 3.0], [8.0, 0.5], [7.0, 4.0]]
    want = [[5.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.0, 0.5], [7.0, 0.5]]
    assert [p.push(np.array(r)).tolist() for r in rows] == want
    p.reset()
    assert p.push(np.array([2.0, 2.0])).tolist() == [2.0, 2.0]
    assert [persist_steps(s, RATE) for s in (0.0, 0.04, 0.2, 0.3, 1.0)] == [1, 1, 2, 3, 10]


def test_a_two_step_burst_is_muted_and_a_lasting_change_is_not() -> None:
    """One region of 4: noise, then at step 60 a one-step excursion (out, and back the next step:
    two large one-step changes), then from step 120 a change that
    moves the region by the same amount every step. With persist_s = 0.3 (3 steps) the burst's
    score falls to the noise level; the lasting change keeps the score it has without persistence."""
    rng = np.random.default_rng(0)
    n = 160
    means = 1.0 + 0.01 * rng.standard_normal((n, 4, 3))
    means[60, 0, 0] += 2.0  # out at step 60, back at 61
    means[120:, 0, 1] += 0.2 * np.arange(n - 120)  # keeps moving
    plain = RegionChannels(RATE, OnsetParams(slow_s=0.0))
    held = RegionChannels(RATE, OnsetParams(slow_s=0.0, persist_s=0.3))
    a = np.array([plain.push(m)[0] for m in means])
    b = np.array([held.push(m)[0] for m in means])
    noise = np.median(a[20:60])
    assert a[60:63].max() > 20 * noise  # without persistence the burst stands out
    assert b[60:63].max() < 3 * noise  # with it, it does not
    assert b[125:].min() > 0.8 * a[125:].min()  # the lasting change does


def test_the_online_region_score_equals_the_offline_channels_with_persistence() -> None:
    rng = np.random.default_rng(3)
    grids = rng.standard_normal((60, 6, 8, 5)).astype(np.float32)
    rs = RegionSurprise(RATE, RegionParams(slow_s=0.5, persist_s=0.3))
    ch = RegionChannels(RATE, OnsetParams(slow_s=0.5, persist_s=0.3))
    for g in grids:
        fast, slow = rs.push(g)
        assert rs.means is not None
        f2, s2, _ = ch.push(rs.means)
        assert (f2, s2) == pytest.approx((fast, slow), rel=1e-9, abs=1e-12)


def test_bad_persistence_is_refused() -> None:
    with pytest.raises(ValueError, match="persist_s"):
        RegionParams(persist_s=-0.1)
    with pytest.raises(ValueError, match="persist_s"):
        OnsetParams(persist_s=float("nan"))
