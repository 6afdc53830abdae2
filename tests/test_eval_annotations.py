"""Annotation loading, validation and the Phase 1 / Phase 2 consensus, against hand-worked cases."""

from __future__ import annotations

import json

import pytest

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.annotations import (
    Annotations,
    Event,
    Interval,
    Verdict,
    confirmed_triggers,
    consensus_events,
    import_csv,
    load_annotations,
    strict_majority,
    write_annotations,
)


def iv(r: str, a: float, b: float, c: str = "spatial") -> Interval:
    return Interval(r, a, b, c)


def test_strict_majority() -> None:
    assert [strict_majority(n) for n in (1, 2, 3, 4, 5, 15)] == [1, 2, 2, 3, 3, 8]


def test_consensus_three_reviewers() -> None:
    # r1 [0,10), r2 [4,12), r3 [8,20): count 1 on [0,4), 2 on [4,10), 2 on [10,12) (r2,r3), 1 on [12,20)
    ph1 = [iv("r1", 0, 10), iv("r2", 4, 12), iv("r3", 8, 20), iv("r3", 30, 31)]
    assert consensus_events(ph1) == [Event(4, 12, "spatial")]  # one maximal span, not [4,10)+[10,12)


def test_consensus_five_reviewers_needs_three() -> None:
    ph1 = [iv("a", 0, 10), iv("b", 2, 8), iv("c", 5, 6), iv("d", 7, 9), iv("e", 50, 51)]
    # coverage: [0,2) 1, [2,5) 2, [5,6) 3, [6,7) 2, [7,8) 3, [8,9) 2 ... -> >= 3 on [5,6) and [7,8)
    assert consensus_events(ph1) == [Event(5, 6, "spatial"), Event(7, 8, "spatial")]
    # two of five is not a majority
    assert consensus_events([iv("a", 0, 10), iv("b", 0, 10), iv("c", 20, 21), iv("d", 30, 31), iv("e", 40, 41)]) == []


def test_consensus_overlapping_categories_are_separate() -> None:
    ph1 = [
        iv("r1", 0, 10, "spatial"),
        iv("r2", 5, 15, "spatial"),
        iv("r1", 6, 9, "environmental"),
        iv("r3", 7, 12, "environmental"),
        iv("r3", 8, 9, "spatial"),  # r3 marks spatial too, inside [8,9): spatial count 3 there, span unchanged
        iv("r2", 0, 20, "behavior"),  # one reviewer only
    ]
    assert consensus_events(ph1) == [Event(5, 10, "spatial"), Event(7, 9, "environmental")]


def test_consensus_same_reviewer_counts_once_and_touching_is_not_overlap() -> None:
    # r1 twice over the same span still is one vote; r2 touches at 5 only
    ph1 = [iv("r1", 0, 5), iv("r1", 1, 4), iv("r2", 5, 9), iv("r3", 20, 22)]
    assert consensus_events(ph1) == []


def test_declared_reviewer_pool_raises_the_bar(tmp_path) -> None:
    p = tmp_path / "a.json"
    doc = {
        "reviewers": ["a", "b", "c", "d"],
        "phase1": [
            {"reviewer": "a", "start_s": 0, "end_s": 4, "category": "spatial"},
            {"reviewer": "b", "start_s": 1, "end_s": 5, "category": "spatial"},
        ],
    }
    p.write_text(json.dumps(doc))
    ann = load_annotations(p)
    assert ann.reviewers == ("a", "b", "c", "d")
    assert ann.consensus() == []  # 2 of 4 is not > 2
    doc["reviewers"] = ["a", "b", "c"]
    p.write_text(json.dumps(doc))
    assert load_annotations(p).consensus() == [Event(1, 4, "spatial")]


def test_phase2_majority_of_voters() -> None:
    ph2 = [
        Verdict("a", 10.0, "agree"),
        Verdict("b", 10.0, "reject"),
        Verdict("c", 10.0, "agree"),
        Verdict("a", 20.0, "agree"),
        Verdict("b", 20.0, "reject"),  # tie -> not confirmed
        Verdict("a", 30.0004, "agree"),
    ]  # 30.0004 rounds to 30.0 ms key, lone agree -> confirmed
    assert confirmed_triggers(ph2) == [10.0, 30.0004]


@pytest.mark.parametrize(
    "entry, fragment",
    [
        ({"reviewer": "r1", "start_s": 5, "end_s": 3, "category": "spatial"}, "phase1[1]: end_s 3.0 < start_s 5.0"),
        (
            {"reviewer": "r1", "start_s": 1, "end_s": 3, "category": "fish"},
            "phase1[1]: unknown category 'fish' (valid: spatial, environmental, behavior)",
        ),
        (
            {"reviewer": "r1", "start_s": 1, "end_s": 61, "category": "spatial"},
            "phase1[1]: end_s 61.0 is past the video duration 60.0 s",
        ),
        (
            {"reviewer": "r1", "start_s": "x", "end_s": 3, "category": "spatial"},
            "phase1[1]: start_s must be a finite number",
        ),
        ({"reviewer": "r1", "end_s": 3, "category": "spatial"}, "phase1[1]: missing key(s) ['start_s']"),
    ],
)
def test_bad_phase1_entries_name_file_and_entry(tmp_path, entry, fragment) -> None:
    p = tmp_path / "ann.json"
    good = {"reviewer": "r1", "start_s": 0, "end_s": 1, "category": "spatial"}
    p.write_text(json.dumps({"phase1": [good, entry]}))
    with pytest.raises(UserError) as exc:
        load_annotations(p, duration_s=60.0)
    msg = str(exc.value)
    assert str(p) in msg and fragment in msg and "\n" not in msg


def test_bad_verdict_and_maneuver(tmp_path) -> None:
    p = tmp_path / "ann.json"
    p.write_text(json.dumps({"phase1": [], "phase2": [{"reviewer": "a", "trigger_s": 3, "verdict": "maybe"}]}))
    with pytest.raises(UserError, match=r"phase2\[0\]: unknown verdict 'maybe' \(valid: agree, reject\)"):
        load_annotations(p)
    p.write_text(json.dumps({"phase1": [], "maneuvers": [{"start_s": 9, "end_s": 2}]}))
    with pytest.raises(UserError, match=r"maneuvers\[0\]: end_s 2.0 < start_s 9.0"):
        load_annotations(p)
    p.write_text("{nope")
    with pytest.raises(UserError, match="not valid JSON"):
        load_annotations(p)


def test_csv_import_and_roundtrip(tmp_path) -> None:
    c = tmp_path / "p1.csv"
    c.write_text("reviewer,start_s,end_s,category\nr1,1.5,4,Spatial\nr2,2,5,spatial\n")
    ann = import_csv(c)
    assert ann.phase1 == (iv("r1", 1.5, 4), iv("r2", 2, 5))
    assert ann.consensus() == [Event(2, 4, "spatial")]
    out = tmp_path / "a.json"
    write_annotations(Annotations(ann.phase1, (Verdict("r1", 9.0, "agree"),)), out)
    back = load_annotations(out)
    assert back.phase1 == ann.phase1 and back.phase2 == (Verdict("r1", 9.0, "agree"),)
    c.write_text("reviewer,start_s,end_s,category\nr1,1,x,spatial\n")
    with pytest.raises(UserError, match=r"p1.csv: line 2: end_s must be a number, got 'x'"):
        import_csv(c)
    c.write_text("reviewer,start,end_s,category\n")
    with pytest.raises(UserError, match=r"missing column\(s\) \['start_s'\]"):
        import_csv(c)
