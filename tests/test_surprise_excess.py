"""Motion-aware normalisation (dino_explorer/companion/surprise/excess.py): affine fit, expectation model,
batch == stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dino_explorer.companion.surprise.excess import (
    CruiseTracker,
    ExcessParams,
    ExcessScorer,
    ExpectedSurprise,
    affine_motion,
    excess_series,
    flow_affine,
    motion_magnitudes,
)
from dino_explorer.companion.surprise.extractor import ExtractorParams, extract

# the compensated variant's error is its own S_t column here (the region score is tested in
# test_surprise_region.py)
POOLED = ExcessParams(score="pooled")


def _grid(h: int = 9, w: int = 16) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    return (xs + 0.5) / w - 0.5, (ys + 0.5) / h - 0.5


@pytest.mark.parametrize(
    ("vx", "vy", "want"),
    [
        # translation (0.01, -0.02): only t
        (lambda x, y: 0.01 + 0 * x, lambda x, y: -0.02 + 0 * y, [0.01, -0.02, 0, 0, 0, 0]),
        # zoom v = 0.05 p: J = 0.05 I -> div 0.1
        (lambda x, y: 0.05 * x, lambda x, y: 0.05 * y, [0, 0, 0.1, 0, 0, 0]),
        # rotation v = 0.03 (-y, x): J_xy = -0.03, J_yx = 0.03 -> curl 0.06
        (lambda x, y: -0.03 * y, lambda x, y: 0.03 * x, [0, 0, 0, 0.06, 0, 0]),
        # shear v = (0.02 x, -0.02 y) -> shear_1 0.04; v = (0.01 y, 0.01 x) -> shear_2 0.02
        (lambda x, y: 0.02 * x, lambda x, y: -0.02 * y, [0, 0, 0, 0, 0.04, 0]),
        (lambda x, y: 0.01 * y, lambda x, y: 0.01 * x, [0, 0, 0, 0, 0, 0.02]),
    ],
)
def test_affine_motion_recovers_hand_built_fields(vx, vy, want):
    x, y = _grid()
    flow = np.stack([vx(x, y), vy(x, y)], -1)
    np.testing.assert_allclose(affine_motion(flow), want, atol=1e-12)


def test_flow_affine_normalises_pixels_and_downsamples():
    # a 640 x 360 px flow of +6.4 px in x and a zoom of 0.05 per normalised unit
    h, w = 360, 640
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    xn, yn = (xs + 0.5) / w - 0.5, (ys + 0.5) / h - 0.5
    flow = np.stack([(6.4 / w + 0.05 * xn) * w, 0.05 * yn * h], -1).astype(np.float32)
    a = flow_affine(flow)
    np.testing.assert_allclose(a, [0.01, 0, 0.1, 0, 0, 0], atol=2e-5)


def test_motion_magnitudes_are_deviations_from_cruise():
    cruise = np.array([0.0, 0.02, 0.02, 0.0, 0.0, 0.0])
    g = motion_magnitudes(np.array([0.01, 0.02, 0.05, -0.04, 0.01, -0.01]), cruise)
    np.testing.assert_allclose(g, 10 * np.array([0.01, 0.03, 0.04, 0.02]))


def test_cruise_tracker_median_ignores_a_short_burst():
    tr = CruiseTracker(rate_hz=10.0, cruise_s=3.0)  # 30 samples
    steady = np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    for _ in range(30):
        g = tr.push(steady)
    np.testing.assert_allclose(g, 0.0)
    burst = steady + np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    for _ in range(5):
        g = tr.push(burst)
    np.testing.assert_allclose(g, [0, 0, 1.0, 0])  # 10 x |0.1 - cruise curl 0|


def test_intercept_only_model_is_a_robust_geometric_baseline():
    m = ExpectedSurprise(0, rate_hz=10.0, params=ExcessParams(memory_s=30.0, warmup=10))
    none = np.zeros(0)
    rng = np.random.default_rng(0)
    s = 0.02 * np.exp(rng.normal(0, 0.1, 400))
    out = [m.push(float(v), none) for v in s]
    assert out[0] == 1.0
    assert abs(math.log(np.median(out[50:]))) < 0.05  # excess ~ 1 on steady noise
    before = m.expected_log(none)
    spike = m.push(2.0, none)  # 100 x the baseline
    assert spike == pytest.approx(2.0 / math.exp(before))
    # Huber clip: one outlier moves log E[S] by at most gain * clip, far less than log 100
    assert m.expected_log(none) - before < 0.1


def test_zero_error_is_no_excess_and_not_fitted():
    m = ExpectedSurprise(0, 10.0)
    assert m.push(0.0, np.zeros(0)) == 0.0
    assert m.n == 0
    with pytest.raises(ValueError, match="finite"):
        m.push(math.nan, np.zeros(0))


def _maneuver_world(n: int = 2400, seed: int = 1) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Errors that grow with ego-motion (curl bursts every 20 s) plus two events without motion."""
    rng = np.random.default_rng(seed)
    affine = np.zeros((n, 6))
    affine[:, 1] = 0.02  # cruise: forward flow
    s = 0.01 * np.exp(rng.normal(0, 0.15, n))
    for start in range(300, n, 200):
        k = np.arange(start, start + 30)
        bump = np.sin(np.pi * (k - start) / 30)
        affine[k, 3] = 0.1 * bump  # yaw: curl
        s[k] *= np.exp(2.5 * bump)  # the error a predictor cannot avoid: up to 12 x
    events = [e for e in (1450.0, 2150.0) if e + 10 <= n]
    for e in events:
        k = np.arange(int(e), int(e) + 10)
        s[k] *= 8.0  # a change in view with no self-motion
    return s, affine, [e / 10.0 for e in events]


def test_compensated_excess_fires_on_events_and_not_on_maneuvers():
    s, affine, event_t = _maneuver_world()
    sig = excess_series({"comp": s, "naive": s, "direct": s}, affine, 10.0, POOLED)
    params = ExtractorParams(alpha=2.5, tau_min=3.0, warmup=200, refractory_sec=3.0)
    comp = [t.t_s for t in extract(sig["comp"], 10.0, params)]
    naive = [t.t_s for t in extract(sig["naive"], 10.0, params)]
    maneuver_t = [k / 10.0 for k in range(300, 2400, 200)]

    def near(ts: list[float], refs: list[float], tol: float = 4.0) -> int:
        return sum(any(abs(t - r - 1.5) <= tol for r in refs) for t in ts)

    assert all(any(abs(t - e) <= 2.0 for t in comp) for e in event_t), comp
    # naive fires on (nearly) every yaw burst, the compensated one learns them within a few
    assert near(naive, maneuver_t) >= 9
    assert near(comp, maneuver_t) <= 3, comp


def test_excess_is_causal():
    s, affine, _ = _maneuver_world(n=800)
    a = excess_series({"comp": s, "direct": s}, affine, 10.0, POOLED)
    s2 = s.copy()
    s2[600:] *= 50.0
    b = excess_series({"comp": s2, "direct": s2}, affine, 10.0, POOLED)
    np.testing.assert_array_equal(a["comp"][:600], b["comp"][:600])
    assert "naive" not in a


def test_batch_series_equals_the_streaming_scorer():
    s, affine, _ = _maneuver_world(n=500)
    tel = np.zeros(0)
    sc = ExcessScorer(10.0, POOLED)
    stream = np.array([sc.push(affine[i], tel, s[i], math.nan, s[i] * 2) for i in range(len(s))])
    batch = excess_series({"comp": s, "direct": s * 2}, affine, 10.0, POOLED)
    np.testing.assert_array_equal(stream[:, 0], batch["comp"])
    np.testing.assert_array_equal(stream[:, 2], batch["direct"])
    assert np.isnan(stream[:, 1]).all()


def test_params_are_checked():
    with pytest.raises(ValueError, match="memory_s"):
        ExcessParams(memory_s=0.0)
    with pytest.raises(ValueError, match="clip"):
        ExcessParams(clip=math.inf)


def test_telemetry_rates_teach_the_compensated_model_without_flow():
    """On the vehicle the ATTITUDE rates are features too: yaw bursts seen only in telemetry (the
    flow says cruise) are learned like the flow's."""
    rng = np.random.default_rng(4)
    n = 1600
    sc = ExcessScorer(10.0, POOLED, telemetry_dims=3)
    naive = ExcessScorer(10.0, POOLED, telemetry_dims=0)
    cruise = np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    peaks_c, peaks_n = [], []
    out_c, out_n = np.zeros(n), np.zeros(n)
    for i in range(n):
        k = (i - 300) % 200 if i >= 300 else 999
        bump = np.sin(np.pi * k / 30) if k < 30 else 0.0
        s = 0.01 * math.exp(rng.normal(0, 0.15) + 2.5 * bump)
        tel = np.array([0.0, 0.0, 0.3 * bump])  # yaw rate, scaled to [-1, 1]
        out_c[i] = sc.push(cruise, tel, s, math.nan, s)[0]
        out_n[i] = naive.push(cruise, np.zeros(0), s, math.nan, s)[0]
    for start in range(300, n, 200):
        peaks_c.append(out_c[start : start + 30].max())
        peaks_n.append(out_n[start : start + 30].max())
    assert min(peaks_n) > 5.0  # without the rates every burst is a large excess
    assert max(peaks_c[2:]) < 2.5 < peaks_c[0]  # the first is a surprise, later ones are expected
    assert sc.comp.w[-1] > 0 and np.allclose(sc.comp.w[1:5], 0.0)  # learned on the yaw rate only


def test_covariance_stays_bounded_without_excitation():
    """Hours of steady cruise (motion features ~0) must not wind the forgetting covariance up."""
    m = ExpectedSurprise(4, rate_hz=10.0, params=ExcessParams(memory_s=10.0))
    g = np.zeros(4)
    for _ in range(20_000):  # ~33 min at 10 Hz with a 10 s memory: 0.99**20000 = 1e-87 unbounded
        m.push(0.01, g)
    assert np.isfinite(m.cov).all() and np.trace(m.cov) <= 5 / 1.0 + 1e-9
    # and it still learns a maneuver afterwards
    first = m.push(0.2, np.array([0.0, 0.0, 1.0, 0.0]))
    for _ in range(30):
        m.push(0.2, np.array([0.0, 0.0, 1.0, 0.0]))
    assert m.push(0.2, np.array([0.0, 0.0, 1.0, 0.0])) < first / 5


def test_broken_motion_input_does_not_poison_the_model():
    sc = ExcessScorer(10.0, POOLED, telemetry_dims=3)
    cruise = np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    for _ in range(100):
        sc.push(cruise, np.zeros(3), 0.01, math.nan, 0.01)
    out = sc.push(np.full(6, np.nan), np.array([np.inf, 0.0, 1e30]), 0.01, math.nan, 0.01)
    assert math.isfinite(out[0]) and np.isfinite(sc.comp.w).all() and np.isfinite(sc.comp.cov).all()
    out = sc.push(np.full(6, 1e12), np.zeros(3), 0.01, math.nan, 0.01)  # absurd but finite flow
    assert math.isfinite(out[0]) and np.isfinite(sc.comp.w).all()
    assert sc.push(cruise, np.zeros(3), 0.01, math.nan, 0.01)[0] == pytest.approx(1.0, rel=0.5)
