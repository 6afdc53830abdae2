"""Region channels (dino_explorer/companion/surprise/onset.py): the offset rule and the frozen reference on
constructed region-mean sequences."""

from __future__ import annotations

import numpy as np
import pytest

from dino_explorer.companion.surprise.onset import OnsetParams, RegionChannels, channel_series, offset_weight

RATE = 10.0


def test_offset_weight_hand_computed():
    ref = np.zeros((3, 2))
    past = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    cur = np.array(
        [
            [2.0, 0.0],  # straight away from the reference: 1
            [0.0, 0.0],  # straight back to it: 0
            [0.0, 1.0],
        ]
    )  # sideways (both 1 from the reference): 1/2
    assert offset_weight(cur, past, ref) == pytest.approx([1.0, 0.0, 0.5])
    # no change at all carries no weight question: the fraction is taken as 0 -> 1/2
    assert offset_weight(past, past, ref) == pytest.approx([0.5, 0.5, 0.5])


def _event_sequence(seed: int = 0, onset_s: float = 8.0, hold_s: float = 6.0, clear_s: float = 4.0) -> tuple:
    """4 regions of 3-D means: 40 s of noise around a fixed state, then region 0 moves slowly
    (``onset_s``) to another state, holds, and returns (``clear_s``) to where it was."""
    rng = np.random.default_rng(seed)
    base = np.array([[1.0, 0.0, 0.0]] * 4)
    t0, n = 40.0, int(90 * RATE)
    t = np.arange(n) / RATE
    up = np.clip((t - t0) / onset_s, 0, 1) - np.clip((t - t0 - onset_s - hold_s) / clear_s, 0, 1)
    seq = base[None] + 0.01 * rng.standard_normal((n, 4, 3))
    seq[:, 0, 1] += 2.0 * up
    return t, seq, (t0, t0 + onset_s), (t0 + onset_s + hold_s, t0 + onset_s + hold_s + clear_s)


def _channels(seq: np.ndarray, params: OnsetParams) -> np.ndarray:
    regions = np.stack([seq, np.full_like(seq, np.nan)], axis=1)
    return channel_series(regions, RATE, params)


def test_reference_channel_rises_through_a_slow_onset_and_not_on_the_return():
    t, seq, (a, b), (_c, d) = _event_sequence()
    ch = _channels(seq, OnsetParams(ref_s=20.0))
    ref = ch[:, 2]
    quiet = ref[(t > 20) & (t < a)]
    onset = ref[(t >= a) & (t <= b)]
    back = ref[(t > d + 1) & (t < d + 15)]
    assert onset.max() > 10 * np.median(quiet)  # the 8 s ramp stands far out of the reference
    # after the return the region is back at the frozen pre-event state: no new departure
    assert back.max() < 0.2 * onset.max()


def test_offset_rule_mutes_the_return_but_not_the_onset():
    t, seq, (a, b), (c, d) = _event_sequence(onset_s=1.0, clear_s=1.0)  # abrupt both ways
    gated = _channels(seq, OnsetParams(ref_s=20.0))
    plain = _channels(seq, OnsetParams(ref_s=0.0))
    on, off = (t >= a) & (t <= b + 0.5), (t >= c) & (t <= d + 0.5)
    for col in (0, 1):  # one-step and slow channels
        assert plain[off, col].max() > 0.5 * plain[on, col].max()  # without the rule the end looks like the onset
        assert gated[on, col].max() > 0.5 * plain[on, col].max()  # the onset keeps its score
        assert gated[off, col].max() < 0.1 * gated[on, col].max()  # the return is muted


def test_a_lasting_change_is_adopted_after_release():
    t, seq, (a, b), _ = _event_sequence(onset_s=1.0, hold_s=60.0, clear_s=1.0)  # a change that stays
    ch = _channels(seq, OnsetParams(ref_s=20.0, release_s=10.0))
    late = ch[(t > b + 25) & (t < b + 45), 2]
    onset = ch[(t >= a) & (t <= b + 1), 2]
    assert late.max() < 0.2 * onset.max()


def test_without_reference_the_channels_match_the_region_score():
    from dino_explorer.companion.surprise.region import RegionParams, RegionSurprise

    rng = np.random.default_rng(3)
    grids = rng.standard_normal((60, 6, 8, 5)).astype(np.float32)
    rs = RegionSurprise(RATE, RegionParams(slow_s=0.5))
    ch = RegionChannels(RATE, OnsetParams(slow_s=0.5))
    for g in grids:
        fast, slow = rs.push(g)
        assert rs.means is not None
        f2, s2, r2 = ch.push(rs.means)
        assert (f2, s2) == pytest.approx((fast, slow), rel=1e-9, abs=1e-12) and np.isnan(r2)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="predict"):
        OnsetParams(predict="gru")
    with pytest.raises(ValueError, match="ref_s"):
        OnsetParams(ref_s=-1.0)
    with pytest.raises(ValueError, match="finite"):
        RegionChannels(RATE).push(np.full((4, 3), np.nan))


def test_the_engine_stage_equals_the_offline_channels_of_its_region_means():
    """[surprise.onset] on: the region detector's channels online are channel_series over the
    region means the replay stores (regions.npy), so the benchmark scores what the daemon runs."""
    from dino_explorer.companion.config import config_from_dict
    from dino_explorer.companion.surprise.detectors.base import StepInputs
    from dino_explorer.companion.surprise.detectors.stages import Stages
    from dino_explorer.companion.surprise.params import onset_params

    cfg = config_from_dict({"surprise": {"onset": {"ref_s": 5.0, "predict": "flow"}}}, env={})
    params = onset_params(cfg)
    assert params is not None and params.ref_s == 5.0 and params.predict == "flow"
    stages = Stages(cfg, 5)
    stage = stages.region_channels()
    rng = np.random.default_rng(4)
    online, stored = [], []
    for i in range(80):
        flow = None if i == 0 else rng.normal(0, 3, (36, 64, 2)).astype(np.float32)
        x = StepInputs(
            index=i,
            t_s=i / RATE,
            z=np.zeros(5, np.float32),
            patches=rng.standard_normal((6, 8, 5)).astype(np.float32),
            cue=np.zeros(2, np.float32),
            telemetry=np.zeros(0, np.float32),
            affine=np.zeros(6),
            flow=flow,
        )
        online.append(stage(x))
        stored.append(stages.region_means())
    offline = channel_series(np.stack(stored), RATE, params)
    assert np.allclose(np.asarray(online, float), offline, rtol=1e-5, atol=1e-7, equal_nan=True)
    assert np.isfinite(offline[1:, 2]).all()  # the reference channel runs


def test_onset_off_in_the_config_means_the_region_score_unchanged():
    from dino_explorer.companion.config import config_from_dict
    from dino_explorer.companion.surprise.params import onset_params

    assert onset_params(config_from_dict({}, env={})) is None
