"""Causal extractor against hand-computed cases (paper Eqs. smoothing / Ω / peak; docs/design.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dino_explorer.companion.surprise.extractor import (
    ExtractorParams,
    StreamingExtractor,
    extract,
    kernel,
    smooth,
)

# σ = 0.1 gives K = 1 and w_1 = exp(-50) ≈ 2e-22 < float eps: smoothing is the identity
# exactly, so thresholds and peaks can be computed by hand on the raw values.
ID = dict(sigma=0.1, refractory_sec=0.0)


def idx(trigs):
    return [t.index for t in trigs]


def stream(scores, rate, params, times=None):
    ex = StreamingExtractor(rate, params)
    out = []
    for i, s in enumerate(scores):
        out += ex.push(float(s), None if times is None else float(times[i]))
    return out


def test_kernel_radius_and_weights():
    assert len(kernel(2.0)) == 7  # K = round(6) = 6
    assert len(kernel(0.1)) == 2  # K = max(1, round(0.3)) = 1
    assert len(kernel(0.5)) == 3  # round(1.5) half-up = 2
    np.testing.assert_allclose(kernel(1.0), [1, math.exp(-0.5), math.exp(-2), math.exp(-4.5)])


def test_smoothing_normalises_over_existing_samples():
    w = [1.0, math.exp(-0.5), math.exp(-2.0), math.exp(-4.5)]
    got = smooth(np.array([1.0, 0, 0, 0, 0]), 1.0)
    expect = [1.0, w[1] / (w[0] + w[1]), w[2] / sum(w[:3]), w[3] / sum(w), 0.0]
    np.testing.assert_allclose(got, expect, rtol=1e-12)


def test_identity_smoothing_for_tiny_sigma():
    x = np.array([0.0, 3.0, 1.0, 7.0])
    assert np.array_equal(smooth(x, 0.1), x)


def test_warmup_boundary():
    s = np.array([0, 0, 5, 0, 0, 0], float)
    # warmup=1: Ω_2 = {1, 2} -> μ = 2.5, sd = 2.5, τ = 2.5 + 0.5·2.5 = 3.75 < 5 -> trigger
    p1 = ExtractorParams(alpha=0.5, tau_min=0.0, warmup=1, window_sec=100, **ID)
    assert idx(extract(s, 1.0, p1)) == [2]
    trig = extract(s, 1.0, p1)[0]
    assert trig.threshold == pytest.approx(3.75) and trig.score == 5.0
    # warmup=2: index 2 is t = 3 > T_warmup = 2, but Ω_2 = {2} so τ = 5 and 5 > 5 fails
    p2 = ExtractorParams(alpha=0.5, tau_min=0.0, warmup=2, window_sec=100, **ID)
    assert idx(extract(s, 1.0, p2)) == []
    # warmup=3: index 2 is inside the warm-up
    p3 = ExtractorParams(alpha=0.0, tau_min=0.0, warmup=3, window_sec=100, **ID)
    assert idx(extract(s, 1.0, p3)) == []


def test_omega_lower_bound_is_inclusive():
    s = np.array([0, 10, 0, 0, 0, 4, 0, 0], float)
    # W_samp = 3: Ω_5 = {2..5} = [0,0,0,4]: μ = 1, sd = √3, τ = 1 + √3 = 2.73 < 4 -> trigger
    p3 = ExtractorParams(alpha=1.0, tau_min=0.0, warmup=0, window_sec=3.0, **ID)
    assert idx(extract(s, 1.0, p3)) == [5]
    assert extract(s, 1.0, p3)[0].threshold == pytest.approx(1 + math.sqrt(3))
    # W_samp = 4: Ω_5 = {1..5} includes the 10: μ = 2.8, sd = √15.36, τ = 6.72 > 4 -> none
    # (index 1: Ω_1 = {0, 1}, μ = 5, sd = 5, τ = 10, and 10 > 10 fails)
    p4 = ExtractorParams(alpha=1.0, tau_min=0.0, warmup=0, window_sec=4.0, **ID)
    assert idx(extract(s, 1.0, p4)) == []


def test_window_seconds_convert_with_rate():
    s = np.array([0, 10, 0, 0, 0, 4, 0, 0], float)
    # 0.3 s at 10 Hz is W_samp = 3, as 3 s at 1 Hz above
    p = ExtractorParams(alpha=1.0, tau_min=0.0, warmup=0, window_sec=0.3, **ID)
    assert idx(extract(s, 10.0, p)) == [5]


def test_plateau_fires_on_its_first_sample_only():
    s = np.array([0, 0, 0, 5, 5, 0, 0], float)
    p = ExtractorParams(alpha=0.0, tau_min=0.0, warmup=1, window_sec=100, **ID)
    # index 3: 0 < 5 >= 5 and 5 > mean{1..3} = 5/3; index 4: 5 < 5 fails
    assert idx(extract(s, 1.0, p)) == [3]


def test_rising_edge_without_fall_is_not_a_peak():
    s = np.array([0, 0, 1, 2, 3, 3.5], float)
    p = ExtractorParams(alpha=0.0, tau_min=0.0, warmup=1, window_sec=100, **ID)
    assert idx(extract(s, 1.0, p)) == []  # the last sample has no S̄_{t+1}


def test_last_sample_never_triggers():
    s = np.zeros(30)
    s[-1] = 9.0
    p = ExtractorParams(alpha=0.0, tau_min=0.0, warmup=2, window_sec=100, **ID)
    assert extract(s, 1.0, p) == []
    assert stream(s, 1.0, p) == []
    s2 = np.append(s, 0.0)  # one more sample confirms it
    assert idx(extract(s2, 1.0, p)) == [29]


def test_tau_min_floor():
    base = np.zeros(20)
    p = ExtractorParams(alpha=0.0, tau_min=0.005, warmup=2, window_sec=100, **ID)
    low = base.copy()
    low[10] = 0.004  # mean of Ω is < 0.004, but τ = max(μ, 0.005) = 0.005 > 0.004
    assert extract(low, 1.0, p) == []
    high = base.copy()
    high[10] = 0.006
    trig = extract(high, 1.0, p)
    assert idx(trig) == [10] and trig[0].threshold == 0.005


def test_refractory_drops_relative_to_last_accepted():
    s = np.zeros(40)
    for i in (10, 14, 18, 21):
        s[i] = 1.0
    # 10 Hz, R = 0.5 s: 14 is 0.4 s after 10 -> dropped; 18 is 0.8 s after the last
    # *accepted* (10) -> kept although 0.4 s after 14; 21 is 0.3 s after 18 -> dropped
    p = ExtractorParams(sigma=0.1, alpha=0.0, tau_min=0.5, warmup=2, window_sec=100, refractory_sec=0.5)
    assert idx(extract(s, 10.0, p)) == [10, 18]
    assert idx(stream(s, 10.0, p)) == [10, 18]
    # exactly R apart is kept (a peak is dropped only when closer than R)
    s2 = np.zeros(30)
    s2[10] = s2[15] = 1.0
    assert idx(extract(s2, 10.0, p)) == [10, 15]


def test_trigger_time_comes_from_timestamps():
    s = np.zeros(12)
    s[6] = 1.0
    t = np.arange(12) * 0.25 + 100.0
    p = ExtractorParams(sigma=0.1, alpha=0.0, tau_min=0.5, warmup=2, window_sec=100)
    (trig,) = extract(s, 4.0, p, times=t)
    assert trig.index == 6 and trig.t_s == 101.5
    (strig,) = stream(s, 4.0, p, times=t)
    assert strig == trig


def test_paper_defaults():
    p = ExtractorParams()
    assert (p.sigma, p.window_sec, p.alpha, p.tau_min, p.warmup, p.refractory_sec) == (2.0, 10.0, 2.5, 0.005, 200, 0.5)


@pytest.mark.parametrize("seed", range(40))
def test_streaming_equals_batch_on_random_signals(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 600))
    x = rng.gamma(2.0, 0.05, n)
    bumps = rng.integers(0, n, size=max(1, n // 40))
    x[bumps] += rng.uniform(0.2, 2.0, size=len(bumps))
    if seed % 3 == 0:
        x = np.round(x, 1)  # plateaus and exact ties
    p = ExtractorParams(
        sigma=float(rng.uniform(0.3, 4.0)),
        window_sec=float(rng.uniform(0.5, 20.0)),
        alpha=float(rng.uniform(-1.0, 4.0)),
        tau_min=float(rng.uniform(0.0, 0.2)),
        warmup=int(rng.integers(0, 100)),
        refractory_sec=float(rng.uniform(0.0, 3.0)),
    )
    rate = float(rng.choice([5.0, 10.0, 15.0, 30.0]))
    times = np.cumsum(rng.uniform(0.5, 1.5, n) / rate) if seed % 2 else None
    b = extract(x, rate, p, times=times)
    s = stream(x, rate, p, times=times)
    assert b == s
    if seed == 1:
        assert len(b) > 0


def test_bad_params_and_scores():
    with pytest.raises(ValueError, match="sigma"):
        ExtractorParams(sigma=0)
    with pytest.raises(ValueError, match="warmup"):
        ExtractorParams(warmup=-1)
    with pytest.raises(ValueError, match="finite"):
        extract(np.array([0.0, np.nan, 1.0]), 10.0)
