"""``dino-explorer metrics`` end to end on small files, and its one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dino_explorer.companion.cli import main


def _files(tmp_path, phase1, triggers_doc):
    ann, trig = tmp_path / "ann.json", tmp_path / "trig.json"
    ann.write_text(json.dumps({"phase1": phase1}))
    trig.write_text(json.dumps(triggers_doc))
    return ann, trig


P1 = [
    {"reviewer": "a", "start_s": 10, "end_s": 14, "category": "spatial"},
    {"reviewer": "b", "start_s": 11, "end_s": 15, "category": "spatial"},
    {"reviewer": "a", "start_s": 40, "end_s": 42, "category": "environmental"},
    {"reviewer": "b", "start_s": 40, "end_s": 43, "category": "environmental"},
]


def test_metrics_cli_plain_triggers(tmp_path, capsys) -> None:
    ann, trig = _files(tmp_path, P1, {"triggers": [{"t_s": 9.5}, {"t_s": 30.0}]})
    rc = main(["metrics", "--annotations", str(ann), "--triggers", str(trig), "--duration-s", "60", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    # consensus events [11,14] and [40,42]; trigger 9.5 hits the first (tol 2), 30 hits nothing
    assert (out["n_events"], out["n_triggers"]) == (2, 2)
    assert out["spcr_p1"] == 0.5 and out["tcr_p1"] == 0.5 and out["peak_f1"] == 0.5
    # 1800 frames; windows [6.5,12.5] and [27,33] = 181 + 181 frames; base frames outside: 60 - 6 - 7 = 47
    assert out["n_raw"] == 1800 and out["n_tx"] == 181 + 181 + 47
    assert out["bsr"] == pytest.approx(1 - 409 / 1800)
    assert "ler" not in out


def test_metrics_cli_replay_file_variant_and_latents(tmp_path, capsys) -> None:
    doc = {
        "rate_hz": 10.0,
        "params": {},
        "variants": {
            "comp": {"triggers": [{"index": 120, "t_s": 12.0, "score": 1, "raw": 1, "threshold": 0.5}]},
            "naive": {"triggers": [{"t_s": 20.0}, {"t_s": 41.0}]},
        },
    }
    ann, trig = _files(tmp_path, P1, doc)
    z = np.ones((600, 4))
    z[300:, 0] = -1.0  # one latent jump at 30 s
    lat = tmp_path / "latents.npy"
    np.save(lat, z)
    args = [
        "metrics",
        "--annotations",
        str(ann),
        "--triggers",
        str(trig),
        "--duration-s",
        "60",
        "--latents",
        str(lat),
        "--rate",
        "10",
        "--json",
    ]
    assert main(args) == 0
    comp = json.loads(capsys.readouterr().out)
    assert comp["spcr_p1"] == 0.5 and comp["tcr_p1"] == 1.0
    # energy sits at samples 300..309 (context 10), all outside [9, 15]: LER = r_low = 1/30
    assert comp["ler"] == pytest.approx(1 / 30)
    assert main([*args, "--variant", "naive"]) == 0
    naive = json.loads(capsys.readouterr().out)
    assert naive["n_triggers"] == 2 and naive["tcr_p1"] == 0.5
    assert main([*args[:-1], "--variant", "naive"]) == 0  # text output
    assert "spcr_p1 50.0%" in capsys.readouterr().out


@pytest.mark.parametrize(
    "bad, fragment",
    [
        ({"reviewer": "a", "start_s": 1, "end_s": 2, "category": "fish"}, "phase1[4]: unknown category 'fish'"),
        ({"reviewer": "a", "start_s": 5, "end_s": 2, "category": "spatial"}, "phase1[4]: end_s 2.0 < start_s 5.0"),
        ({"reviewer": "a", "start_s": 5, "end_s": 99, "category": "spatial"}, "past the video duration 60.0 s"),
    ],
)
def test_metrics_cli_bad_annotations_one_line(tmp_path, capsys, bad, fragment) -> None:
    ann, trig = _files(tmp_path, [*P1, bad], {"triggers": []})
    rc = main(["metrics", "--annotations", str(ann), "--triggers", str(trig), "--duration-s", "60", "--json"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and str(ann) in err and fragment in err and "Traceback" not in err


def test_metrics_cli_bad_triggers(tmp_path, capsys) -> None:
    ann, trig = _files(tmp_path, P1, {"variants": {"comp": {"triggers": []}}})
    rc = main(
        ["metrics", "--annotations", str(ann), "--triggers", str(trig), "--duration-s", "60", "--variant", "fancy"]
    )
    assert rc == 2 and "no variant 'fancy' (valid: comp)" in capsys.readouterr().err
    trig.write_text(json.dumps({"triggers": [{"t": 3}]}))
    rc = main(["metrics", "--annotations", str(ann), "--triggers", str(trig), "--duration-s", "60"])
    assert rc == 2 and "triggers[0]: t_s must be a finite number" in capsys.readouterr().err
