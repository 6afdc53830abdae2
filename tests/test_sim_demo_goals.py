"""The demo's goal check (sim/demo_goals.py) on hand-built trigger lists."""

from __future__ import annotations

import pytest

from companion.eval.annotations import parse_annotations
from companion.eval.metrics import bandwidth, build_reference
from dino_explorer.sim.demo_goals import evaluate

ANN = {
    "phase1": [{"reviewer": "sim", "start_s": 40.0, "end_s": 46.0, "category": "spatial"},
               {"reviewer": "sim", "start_s": 70.0, "end_s": 76.0, "category": "environmental"}],
    "maneuvers": [{"start_s": 52.0, "end_s": 57.0, "kind": "yaw_turn"}],
}


def _ref():
    return build_reference(parse_annotations(ANN, "ann", 90.0))


def test_goals_pass_when_live_hits_both_events_and_naive_fires_in_the_maneuver():
    g = evaluate([41.0, 71.0], [41.0, 54.0, 71.0], [41.0, 54.0, 85.0], _ref(), 90.0, 20.0)
    assert (g.comp.peak_f1, g.naive.peak_f1) == (1.0, pytest.approx(0.8))  # 2/3 precision, full recall
    assert (g.comp.false_in_maneuvers, g.naive.false_in_maneuvers) == (0, 1)
    assert g.direct.false_alarms == 2 and g.direct.false_in_maneuvers == 1
    # uniform at the period whose BSR is closest to two 6 s windows over 90 s: every 30 s, at
    # 30 and 60 s, both outside the events' ±2 s
    target = bandwidth(90.0, [41.0, 71.0]).bsr
    assert g.uniform_period_s == 30.0 and g.uniform.bsr == pytest.approx(target)
    assert g.uniform.peak_f1 == 0.0
    assert g.minutes_after_warmup == pytest.approx(70 / 60)
    assert g.goal1 and g.goal2 and g.goal3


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

    # events around 30 s and 60 s: the 30 s timer fires inside both windows
    ann = {"phase1": [{"reviewer": "sim", "start_s": 31.0, "end_s": 38.0, "category": "spatial"},
                      {"reviewer": "sim", "start_s": 58.0, "end_s": 64.0, "category": "spatial"}]}
    ref = build_reference(parse_annotations(ann, "ann", 90.0))
    g = evaluate([33.0, 60.0], [], [], ref, 90.0, 20.0)
    assert g.uniform_period_s == 30.0 and g.uniform.peak_f1 == 1.0 and g.comp.peak_f1 == 1.0
    assert not g.goal1  # +10 over a perfect timer is impossible
    text = "\n".join(lines(g))
    assert "cannot be reached here" in text
    # an ordinary dive (the timer misses) prints no such line
    assert "cannot be reached" not in "\n".join(lines(evaluate([41.0, 71.0], [], [], _ref(), 90.0, 20.0)))
