"""Every metric against values worked out by hand on small constructed cases."""

from __future__ import annotations

import numpy as np
import pytest

from dino_explorer.companion.eval.annotations import Annotations, Event, Interval, Maneuver, Verdict
from dino_explorer.companion.eval.metrics import (
    Reference,
    bandwidth,
    build_reference,
    consensus_scores,
    false_alarms,
    fpsr,
    latent_change_energy,
    ler,
    peak_f1,
    pool,
    score,
)

E = Event


def test_spcr_tcr_tolerance_boundaries() -> None:
    ref = Reference((E(10, 12), E(30, 30.5), E(50, 55)))
    # 8.0 is exactly start - tol (hit), 32.5 exactly end + tol (hit), 32.6 misses, 47.9 misses
    c = consensus_scores([8.0, 32.5, 32.6, 47.9], ref, tol=2.0)
    assert (c.n_events_hit, c.n_triggers_p1) == (2, 2)
    assert c.spcr_p1 == pytest.approx(2 / 3) and c.tcr_p1 == pytest.approx(2 / 4)
    # tol = 0: only inside the interval itself
    c0 = consensus_scores([10.0, 12.0, 12.01, 52], ref, tol=0.0)
    assert (c0.n_events_hit, c0.n_triggers_p1) == (2, 3)


def test_empty_trigger_list_and_empty_events() -> None:
    ref = Reference((E(1, 2),))
    c = consensus_scores([], ref)
    assert c.spcr_p1 == 0.0 and c.tcr_p1 is None and c.n_triggers == 0
    assert peak_f1([], ref.p1_events).f1 == 0.0
    c2 = consensus_scores([5.0], Reference(()))
    assert c2.spcr_p1 is None and c2.tcr_p1 == 0.0 and c2.dr is None


def test_phase2_variants_and_dr() -> None:
    # P1 events: [10,20] and [40,41]; reviewers confirm triggers at 21.5 (inside P1 tol -> not new),
    # 60 and 80 (new); 100 is rejected.
    ann = Annotations(
        phase1=(
            Interval("a", 10, 20, "spatial"),
            Interval("b", 10, 20, "spatial"),
            Interval("a", 40, 41, "behavior"),
            Interval("b", 40, 41, "behavior"),
        ),
        phase2=(
            Verdict("a", 21.5, "agree"),
            Verdict("a", 60, "agree"),
            Verdict("b", 60, "agree"),
            Verdict("a", 80, "agree"),
            Verdict("a", 100, "reject"),
        ),
    )
    ref = build_reference(ann, tol=2.0)
    assert ref.p1_events == (E(10, 20, "spatial"), E(40, 41, "behavior"))
    assert ref.p2_confirmed == (21.5, 60.0, 80.0) and ref.p2_new == (60.0, 80.0)
    # triggers: 15 (P1), 21.5 (P1, tol), 61 (P2 new, within tol of 60), 100 (false), 200 (false)
    c = consensus_scores([15, 21.5, 61, 100, 200], ref, tol=2.0)
    assert c.spcr_p1 == pytest.approx(1 / 2)  # [40,41] missed
    assert c.spcr_p1p2 == pytest.approx((1 + 1) / (2 + 2))  # 60 hit, 80 missed
    assert c.tcr_p1 == pytest.approx(2 / 5) and c.tcr_p1p2 == pytest.approx(3 / 5)
    assert c.dr == pytest.approx(2 / 2)
    # peak reference = 2 P1 events + 3 confirmed points; matching: 15-[10,20], 21.5-21.5pt, 61-60pt -> 3
    p = peak_f1([15, 21.5, 61, 100, 200], ref.peak_events, tol=2.0)
    assert (p.n_matched, p.precision, p.recall) == (3, 3 / 5, 3 / 5)
    assert p.f1 == pytest.approx(0.6)


def test_peak_f1_is_one_to_one_and_maximum() -> None:
    # Triggers 9 and 11 both hit [10,10]; trigger 11 also hits [13,13]. Greedy 11->[10] would leave
    # 9 unmatched; the maximum matching is 9->[10], 11->[13] = 2.
    events = (E(10, 10), E(13, 13))
    p = peak_f1([11.0, 9.0], events, tol=2.0)
    assert p.n_matched == 2 and p.f1 == 1.0
    # three triggers on one event: one match -> P = 1/3, R = 1, F1 = 0.5
    p3 = peak_f1([10, 10.5, 11], (E(10, 12),), tol=2.0)
    assert (p3.n_matched, p3.f1) == (1, pytest.approx(0.5))
    assert peak_f1([50.0], events).f1 == 0.0


def test_fpsr_and_maneuver_false_alarms() -> None:
    ref = Reference((E(10, 12),), maneuvers=(Maneuver(30, 35, "yaw"),))
    comp = false_alarms([11, 40], ref)  # 40: false, not in [28,37]
    naive = false_alarms([11, 29, 36.9, 40, 70], ref)  # 29, 36.9 in maneuver window; 40, 70 not
    assert (comp.n_false, comp.n_false_maneuver) == (1, 0)
    assert (naive.n_false, naive.n_false_maneuver) == (4, 2)
    assert fpsr(comp.n_false, naive.n_false).fpsr == pytest.approx(1 - 1 / 4)
    assert fpsr(3, 2).fpsr == pytest.approx(-0.5)  # worse than naive: negative, not clipped
    zero = fpsr(0, 0)  # naive has no false alarm: undefined
    assert zero.fpsr is None and (zero.n_false_comp, zero.n_false_naive) == (0, 0)
    assert fpsr(2, 0).fpsr is None


def test_bsr_base_rate_only() -> None:
    b = bandwidth(10.0, [], camera_fps=30)
    # 300 frames, base frames 0, 30, ..., 270 -> 10
    assert (b.n_raw, b.n_tx) == (300, 10) and b.bsr == pytest.approx(1 - 10 / 300)


def test_bsr_window_at_video_edges_and_union() -> None:
    # trigger at 0: frames 0..90 (k/30 <= 3) = 91, plus base frames 120..270 = 6 -> 97
    assert bandwidth(10.0, [0.0]).n_tx == 97
    # trigger at 10 (end): frames k/30 >= 7 -> 210..299 = 90, base 0..180 = 7 -> 97
    assert bandwidth(10.0, [10.0]).n_tx == 97
    # triggers at 4 and 5 overlap: union [1, 8] = frames 30..240 = 211, base 0 and 270 -> 213
    b = bandwidth(10.0, [4.0, 5.0])
    assert b.n_tx == 213 and b.bsr == pytest.approx(1 - 213 / 300)
    # beyond the video: a trigger at 20 s sends nothing extra
    assert bandwidth(10.0, [20.0]).n_tx == 10
    # every frame sent -> BSR 0
    assert bandwidth(4.0, [2.0]).bsr == 0.0


def test_bsr_non_integer_rate() -> None:
    # 2 s at 25 fps, base 1 fps -> frames 0..49, base 0 and 25
    assert bandwidth(2.0, [], camera_fps=25).n_tx == 2
    # 1 s at 2.5 fps camera: N_raw = round half up (2.5) = 3 frames at 0, 0.4, 0.8 s; base ticks at
    # 0 s -> frame 0 and at 1 s -> frame ceil(2.5) = 3, which does not exist -> 1 frame sent
    b = bandwidth(1.0, [], camera_fps=2.5)
    assert (b.n_raw, b.n_tx) == (3, 1)


def test_ler_hand_computed() -> None:
    # C = 1, 2-D latents. delta_s = 1 - cos(z_s, z_{s-1}).
    z = np.array([[1, 0], [1, 0], [0, 1], [0, 1], [1, 0], [0, 0]], dtype=float)
    # deltas: s0 -> 0 (no context); s1 cos=1 -> 0; s2 -> 1; s3 -> 0; s4 -> 1; s5 zero norm -> 0
    # median over s=1..5 of [0,1,0,1,0] = 0 -> e = [0,0,1,0,1,0]
    e = latent_change_energy(z, 1)
    assert e.tolist() == [0, 0, 1, 0, 1, 0]
    times = np.arange(6, dtype=float)
    # trigger at 2.0 with window 1 s covers s1..s3 -> captured 1 + r_low * 1
    r = ler(z, times, [2.0], context=1, r_low=0.1, window_s=1.0)
    assert r.e_total == 2.0 and r.e_captured == pytest.approx(1.1) and r.ler == pytest.approx(0.55)
    assert ler(z, times, [], context=1, r_low=0.1, window_s=1.0).ler == pytest.approx(0.1)


def test_ler_context_two_and_median_shift() -> None:
    z = np.array([[1, 0], [1, 0], [1, 1], [1, 0], [0, 1]], dtype=float)
    # s=2: mu=(1,0), cos=1/sqrt2 -> d=1-0.70711; s=3: mu=(1,.5) cos=1/sqrt(1.25); s=4: mu=(1,.5) cos=.5/sqrt(1.25)
    d2 = 1 - 1 / np.sqrt(2)
    d3 = 1 - 1 / np.sqrt(1.25)
    d4 = 1 - 0.5 / np.sqrt(1.25)
    med = np.median([d2, d3, d4])
    expect = [0, 0, max(d2 - med, 0), max(d3 - med, 0), max(d4 - med, 0)]
    assert latent_change_energy(z, 2) == pytest.approx(expect)


def test_score_and_pool() -> None:
    ref = Reference((E(10, 12),))
    s1 = score([11.0], ref, 20.0)
    s2 = score([5.0, 15.0], Reference((E(1, 2), E(14, 14))), 20.0)
    assert s1.to_dict()["spcr_p1"] == 1.0 and s2.consensus.spcr_p1 == 0.5
    p = pool([s1, s2])
    assert p.consensus.spcr_p1 == pytest.approx(2 / 3) and p.consensus.tcr_p1 == pytest.approx(2 / 3)
    assert p.peak.n_matched == 2 and p.peak.f1 == pytest.approx(2 / 3)
    assert p.bandwidth.n_raw == 1200 and p.bandwidth.n_tx == s1.bandwidth.n_tx + s2.bandwidth.n_tx
    assert p.energy is None
    with pytest.raises(ValueError, match="latent_times"):
        score([1.0], ref, 20.0, latents=np.zeros((3, 2)))
