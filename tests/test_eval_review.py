"""Review kit: which triggers go to which reviewer, the clips, the form, and merging verdicts."""

from __future__ import annotations

import csv
import json

import av
import pytest

from dino_explorer.companion.cli import main
from dino_explorer.companion.eval.annotations import Annotations, Interval, Verdict, load_annotations
from dino_explorer.companion.eval.review import merge_verdicts, plan_review
from tests.test_eval_baselines import make_cut_clip

ANN = {
    "phase1": [
        {"reviewer": "a", "start_s": 0.5, "end_s": 1.0, "category": "spatial"},
        {"reviewer": "b", "start_s": 3.0, "end_s": 3.5, "category": "behavior"},
    ],
    "sim_ground_truth": {"kept": True},
}


def test_plan_review_per_reviewer() -> None:
    ann = Annotations(phase1=(Interval("a", 0.5, 1.0, "spatial"), Interval("b", 3.0, 3.5, "behavior")))
    items = plan_review([3.2, 0.8, 2.0, 1.0], ann)
    assert [(it.trigger_s, it.reviewers) for it in items] == [
        (0.8, ("b",)),
        (1.0, ("b",)),
        (2.0, ("a", "b")),
        (3.2, ("a",)),
    ]
    assert [it.reviewers for it in plan_review([2.0], ann, tol=0.9)] == [("a", "b")]
    assert plan_review([2.0], ann, tol=1.0) == []  # on the edge of both widened (closed) intervals


def test_merge_replaces_same_reviewer_and_trigger() -> None:
    ann = Annotations(phase2=(Verdict("a", 2.0, "reject"), Verdict("b", 2.0, "agree")))
    merged = merge_verdicts(ann, [Verdict("a", 2.0004, "agree"), Verdict("a", 5.0, "reject")])
    assert merged.phase2 == (Verdict("a", 2.0004, "agree"), Verdict("b", 2.0, "agree"), Verdict("a", 5.0, "reject"))


def test_review_export_and_import_cli(tmp_path, capsys) -> None:
    clip = make_cut_clip(tmp_path / "dive.mp4", n=120)  # 4 s at 30 fps
    ann = tmp_path / "ann.json"
    ann.write_text(json.dumps(ANN))
    trig = tmp_path / "trig.json"
    trig.write_text(json.dumps({"triggers": [{"t_s": 0.8}, {"t_s": 2.0}, {"t_s": 3.2}]}))
    out = tmp_path / "review"
    rc = main(
        [
            "review",
            "export",
            "--video",
            str(clip),
            "--annotations",
            str(ann),
            "--triggers",
            str(trig),
            "--out",
            str(out),
            "--window",
            "0.5",
        ]
    )
    assert rc == 0
    with (out / "review_form.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["reviewer"], r["trigger_s"], r["verdict"]) for r in rows] == [
        ("b", "0.800", ""),
        ("a", "2.000", ""),
        ("b", "2.000", ""),
        ("a", "3.200", ""),
    ]
    # the clip of the trigger at 2.0 holds frames 1.5 .. 2.5 s = frames 45 .. 75
    with av.open(str(out / rows[1]["clip"])) as c:
        assert sum(1 for _ in c.decode(video=0)) == 31
    with av.open(str(out / rows[0]["clip"])) as c:  # 0.3 .. 1.3 s = frames 9 .. 39
        assert sum(1 for _ in c.decode(video=0)) == 31
    capsys.readouterr()
    # fill the form: two agree on 2.0, one row left blank
    rows[1]["verdict"], rows[2]["verdict"], rows[0]["verdict"] = "agree", "Agree", "reject"
    form = tmp_path / "filled.csv"
    with form.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    assert main(["review", "import", "--annotations", str(ann), "--form", str(form)]) == 0
    assert "merged 3 verdicts (1 blank rows skipped)" in capsys.readouterr().out
    back = load_annotations(ann)
    assert back.phase2 == (Verdict("b", 0.8, "reject"), Verdict("a", 2.0, "agree"), Verdict("b", 2.0, "agree"))
    assert json.loads(ann.read_text())["sim_ground_truth"] == {"kept": True}
    # a bad verdict names the form, line and the valid choices
    rows[3]["verdict"] = "maybe"
    with form.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    assert main(["review", "import", "--annotations", str(ann), "--form", str(form)]) == 2
    err = capsys.readouterr().err
    assert "filled.csv: line 5: unknown verdict 'maybe' (valid: agree, reject)" in err


def test_review_export_bad_video(tmp_path, capsys) -> None:
    ann = tmp_path / "ann.json"
    ann.write_text(json.dumps(ANN))
    rc = main(
        [
            "review",
            "export",
            "--video",
            str(tmp_path / "none.mp4"),
            "--annotations",
            str(ann),
            "--triggers",
            str(ann),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 2 and "none.mp4: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["review"])
