"""dino_explorer/benchmarks/sampled.py: pooled figures and bootstrap intervals over dives, on hand-made counts."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from dino_explorer.benchmarks.sampled import summarize
from dino_explorer.benchmarks.sampled_sets import BASES


def _counts() -> dict[str, np.ndarray]:
    # two event dives and one event-free dive
    c = {
        "matched": [4, 2, 0],
        "triggers": [5, 4, 1],
        "events": [5, 3, 0],
        "hit": [4, 2, 0],
        "tx": [900, 1000, 700],
        "raw": [5400, 5400, 5400],
        "fa_man": [0, 1, 1],
        "fa_man_naive": [2, 3, 1],
        "quiet_fa": [0, 0, 1],
        "quiet_min": [0, 0, 8 / 3],
        "n_matched": [3, 2, 0],
        "n_trig": [8, 6, 2],
        "d_matched": [3, 1, 0],
        "d_trig": [6, 5, 2],
        "u_matched": [1.5, 1.0, 0],
        "u_trig": [6, 6, 6],
    }
    return {k: np.asarray(v, float) for k, v in c.items()}


def test_pooled_figures_and_goals_hand_computed():
    r = summarize(_counts())
    p = r["point"]
    assert p["f1"] == pytest.approx(2 * 6 / (10 + 8))  # P = 6/10, R = 6/8 -> F1 = 2M / (T + E)
    assert p["uniform_f1"] == pytest.approx(2 * 2.5 / (18 + 8))
    assert p["spcr"] == pytest.approx(6 / 8)
    assert p["bsr"] == pytest.approx(1 - 2600 / 16200)
    assert p["maneuver_ratio"] == pytest.approx(2 / 6)
    assert p["quiet_per_min"] == pytest.approx(1 / (8 / 3))
    g = r["goals"]
    assert not g["goal_f1"]  # 66.7 % < 70 %
    assert not g["goal_spcr"] and g["goal_bsr"] and g["goal_maneuver"] and g["goal_quiet"]


def test_bootstrap_interval_brackets_the_point_and_is_deterministic():
    a, b = summarize(_counts(), seed=1), summarize(_counts(), seed=1)
    assert a["ci90"] == b["ci90"]
    lo, hi = a["ci90"]["f1"]
    assert lo <= a["point"]["f1"] <= hi and lo < hi


def test_seed_blocks_are_disjoint():
    starts = sorted(s for pair in BASES.values() for s in pair)
    assert all(b - a >= 500 for a, b in itertools.pairwise(starts))
