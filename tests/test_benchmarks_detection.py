"""dino_explorer/benchmarks/detection.py: the goal checks on a hand-made bench result, and the named dive sets."""

from __future__ import annotations

import pytest

from dino_explorer.benchmarks.detection import SCENARIOS, SETS, Dive, goals
from dino_explorer.sim.world import load_scenario


def _row(method: str, value: float, **kw: float) -> dict:
    base = {
        "method": method,
        "value": value,
        "peak_f1": 0.0,
        "spcr_p1": 0.0,
        "bsr": 0.9,
        "n_triggers": 0,
        "n_false": 0,
        "n_false_maneuver": 0,
    }
    return base | kw


def _doc(comp_man: int, naive_man: int, quiet_false: int) -> dict:
    per = {
        "mix": [_row("comp", 2.5, n_false=1), _row("naive", 2.5, n_false=2)],
        "heavy_dive": [_row("comp", 2.5, n_false_maneuver=comp_man), _row("naive", 2.5, n_false_maneuver=naive_man)],
        "quiet": [_row("comp", 2.5, n_false=quiet_false), _row("naive", 2.5, n_false=5)],
    }
    ops = [
        _row("comp", 2.5, peak_f1=0.70, spcr_p1=0.9, bsr=0.8, n_triggers=20),
        _row("naive", 2.5, peak_f1=0.60),
        _row("direct", 2.5, peak_f1=0.65),
        _row("uniform", 30.0, peak_f1=0.55),
    ]
    videos = [{"name": n, "duration_s": 180.0} for n in per]
    return {"operating_points": ops, "per_video": per, "videos": videos}


DIVES = (Dive("mix", 1, "", "mixed"), Dive("heavy", 2, "", "maneuvers"), Dive("quiet", 3, "", "quiet"))


def test_goals_pass_and_fail_at_their_bounds():
    g = goals(_doc(comp_man=5, naive_man=10, quiet_false=2), DIVES, 2.5)
    assert g["goal1"] and g["goal2"] and g["goal3"]
    assert g["fpsr_maneuver_heavy"] == pytest.approx(0.5)
    assert g["quiet_minutes"] == pytest.approx(160 / 60)  # 180 s less the 20 s warm-up
    assert g["quiet_false_per_min"] == pytest.approx(2 / (160 / 60))
    g = goals(_doc(comp_man=6, naive_man=10, quiet_false=3), DIVES, 2.5)
    assert g["goal1"] and not g["goal2"] and not g["goal3"]  # 6 > 5.5; 3 in 2.67 min > 1/min


def test_goal1_needs_ten_points_over_uniform():
    doc = _doc(0, 1, 0)
    doc["operating_points"][3]["peak_f1"] = 0.61  # comp 0.70 < 0.61 + 0.10
    assert not goals(doc, DIVES, 2.5)["goal1"]


def test_named_sets_are_valid_and_disjoint():
    seeds = {d.seed for s in SETS.values() for d in s}
    assert len(seeds) == sum(len(s) for s in SETS.values())
    for s in SETS.values():
        for d in s:
            assert d.kind in ("mixed", "maneuvers", "quiet")
            if d.scenario:
                load_scenario(SCENARIOS / d.scenario)  # one-line error if a file is invalid
    assert not {d.scenario for d in SETS["holdout"] if d.scenario} & {d.scenario for d in SETS["tune"]}
