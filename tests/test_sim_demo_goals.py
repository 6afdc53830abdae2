"""The demo's goal check (dino_explorer/sim/demo_goals.py) on hand-built trigger lists."""

from __future__ import annotations

import pytest

from dino_explorer.companion.eval.annotations import parse_annotations
from dino_explorer.companion.eval.metrics import build_reference
from dino_explorer.sim.demo_goals import evaluate, uniform_score

ANN = {
    "phase1": [
        {"reviewer": "sim", "start_s": 40.0, "end_s": 46.0, "category": "spatial"},
        {"reviewer": "sim", "start_s": 70.0, "end_s": 76.0, "category": "environmental"},
    ],
    "maneuvers": [{"start_s": 52.0, "end_s": 57.0, "kind": "yaw_turn"}],
}


def _ref():
    return build_reference(parse_annotations(ANN, "ann", 90.0))


def test_goals_pass_when_live_hits_both_events_and_naive_fires_in_the_maneuver():
    g = evaluate([41.0, 71.0], [41.0, 54.0, 71.0], [41.0, 54.0, 85.0], _ref(), 90.0, 20.0)
    assert (g.comp.peak_f1, g.naive.peak_f1) == (1.0, pytest.approx(0.8))  # 2/3 precision, full recall
    assert (g.comp.false_in_maneuvers, g.naive.false_in_maneuvers) == (0, 1)
    assert g.direct.false_alarms == 2 and g.direct.false_in_maneuvers == 1
    # the timer's budget is its mean over phases: every 45 s ticks twice at most phases (like the
    # live triggers), every 30 s three times
    assert g.uniform_period_s == 45.0
    # every 45 s, phases j * 45/16: hit windows [38, 48] and [68, 78]; j = 0 ticks once (45: F1 2/3),
    # j = 1, 9, 10, 11, 14, 15 tick twice with one hit (F1 1/2), the other 9 phases hit nothing
    assert g.uniform.peak_f1 == pytest.approx((2 / 3 + 6 * 0.5) / 16)
    assert g.minutes_after_warmup == pytest.approx(70 / 60)
    assert g.goal1 and g.goal2 and g.goal3


def test_uniform_timer_is_averaged_over_its_phases():
    # every 30 s, phases j * 1.875 s: the ticks at phi + 30 and phi + 60 hit both events' windows
    # ([38, 48], [68, 78]) for phi in [8, 18], i.e. j = 5..9; those phases tick 3 times (F1 = 0.8),
    # every other phase hits nothing
    u = uniform_score(_ref(), 90.0, 30.0)
    assert u.peak_f1 == pytest.approx(5 * 0.8 / 16)
    assert u.triggers == pytest.approx((2 + 15 * 3) / 16)  # phase 0: 30 and 60 only
    assert u.spcr == pytest.approx(5 / 16)


def test_goals_fail_on_misses_maneuver_alarms_and_chatter():
    chatter = [22.0, 24.0, 31.0, 41.0, 48.0, 50.0, 54.0, 59.0, 62.0, 85.0]
    g = evaluate(chatter, [54.0], [41.0], _ref(), 90.0, 20.0)
    # 41 and 48 hit the first event ([38, 48] with the 2 s tolerance); 50, 54, 59 lie in the
    # maneuver's [50, 59]
    assert g.comp.false_alarms == 8 and g.comp.false_in_maneuvers == 3
    assert not g.goal1  # precision 2/10
    assert not g.goal2  # 3 > 0.55 x 1
    assert not g.goal3  # 8 in 70 s


def test_goal_line_says_when_the_timer_alone_hits_every_event() -> None:
    from dino_explorer.sim.demo_goals import lines

    # two events covering the dive: every 45 s, each phase but 0 ticks once in each (F1 1); phase
    # 0 ticks at 45 s only (F1 2/3)
    ann = {
        "phase1": [
            {"reviewer": "sim", "start_s": 1.0, "end_s": 44.0, "category": "spatial"},
            {"reviewer": "sim", "start_s": 46.0, "end_s": 89.0, "category": "spatial"},
        ]
    }
    ref = build_reference(parse_annotations(ann, "ann", 90.0))
    g = evaluate([10.0, 60.0], [], [], ref, 90.0, 20.0)
    assert g.uniform_period_s == 45.0 and g.comp.peak_f1 == 1.0
    assert g.uniform.peak_f1 == pytest.approx((15 + 2 / 3) / 16)
    assert not g.goal1  # +10 over a perfect timer is impossible
    text = "\n".join(lines(g))
    assert "cannot be reached here" in text
    # an ordinary dive (the timer misses) prints no such line
    assert "cannot be reached" not in "\n".join(lines(evaluate([41.0, 71.0], [], [], _ref(), 90.0, 20.0)))
