"""Replay and extract end to end on a generated clip, plus their user-facing errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dino_explorer.companion.cli import main
from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.replay import SIGNAL_COLUMNS, run_replay
from dino_explorer.companion.surprise.extractor import ExtractorParams, extract


@pytest.fixture(scope="module")
def replayed(scene_change_video, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    cfg_path = out / "cfg.toml"
    # hidden 16: what is checked here is the replay's plumbing, which the GRU's size does not change
    cfg_path.write_text("[extractor]\nwarmup = 30\n[predictor]\nhidden = 16\n")
    rc = main(
        [
            "replay",
            str(scene_change_video),
            "--out",
            str(out / "o"),
            "--config",
            str(cfg_path),
            "--baselines",
            "naive,direct",
            "--no-progress",
        ]
    )
    assert rc == 0
    return out / "o"


@pytest.mark.slow  # replays a video through every variant (module fixture)
def test_replay_writes_all_outputs(replayed):
    for name in ("signals.csv", "latents.npy", "triggers.json", "surprise.png"):
        assert (replayed / name).stat().st_size > 0
    with (replayed / "signals.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == SIGNAL_COLUMNS
    assert len(rows) == 100  # 10 s at 10 Hz
    t = np.array([float(r["t_s"]) for r in rows])
    np.testing.assert_allclose(t, np.arange(100) / 10.0, atol=1e-6)
    assert [int(r["frame_index"]) for r in rows[:4]] == [0, 3, 6, 9]
    lat = np.load(replayed / "latents.npy")
    assert lat.shape == (100, 24) and np.isfinite(lat).all()


@pytest.mark.slow  # replays a video through every variant (module fixture)
def test_cut_is_detected_by_every_variant(replayed):
    trig = json.loads((replayed / "triggers.json").read_text())
    assert trig["rate_hz"] == 10.0 and trig["params"]["warmup"] == 30
    for variant in ("comp", "naive", "direct"):
        times = [t["t_s"] for t in trig["variants"][variant]["triggers"]]
        assert any(7.9 <= t <= 8.4 for t in times), (variant, times)


@pytest.mark.slow  # replays a video through every variant (module fixture)
def test_panning_motion_cue_has_the_right_sign(replayed):
    # the view slides right over the texture by 1 px per 3 frames = 10 px/s: content moves
    # left, so mean v_x < 0 at about -1 px per analysis step / 160 px width
    with (replayed / "signals.csv").open() as fh:
        mx = np.array([float(r["m_x"]) for r in csv.DictReader(fh)])
    assert np.median(mx[1:79]) == pytest.approx(-1 / 160, rel=0.35)


@pytest.mark.slow  # replays a video through every variant (module fixture)
def test_replay_triggers_equal_the_extract_verb(replayed, capsys):
    trig = json.loads((replayed / "triggers.json").read_text())
    rc = main(["extract", str(replayed / "signals.csv"), "--column", "s_comp", "--warmup", "30", "--json"])
    assert rc == 0
    got = json.loads(capsys.readouterr().out)["triggers"]
    want = trig["variants"]["comp"]["triggers"]
    assert [(g["index"], g["t_s"]) for g in got] == [(w["index"], w["t_s"]) for w in want]


def test_extract_uses_index_over_rate_without_t_s(tmp_path, capsys):
    p = tmp_path / "s.csv"
    vals = np.zeros(40)
    vals[25] = 1.0
    p.write_text("score\n" + "\n".join(str(v) for v in vals) + "\n")
    # the paper's floor: the default one is the excess mode's (a ratio, 3.0), above this signal
    rc = main(
        [
            "extract",
            str(p),
            "--column",
            "score",
            "--rate",
            "4",
            "--warmup",
            "5",
            "--sigma",
            "0.1",
            "--tau-min",
            "0.005",
            "--json",
        ]
    )
    assert rc == 0
    (t,) = json.loads(capsys.readouterr().out)["triggers"]
    assert t["index"] == 25 and t["t_s"] == 25 / 4
    expect = extract(vals, 4.0, ExtractorParams(sigma=0.1, warmup=5))[0]
    assert t["threshold"] == pytest.approx(expect.threshold)


@pytest.mark.parametrize(
    ("content", "args", "message"),
    [
        ("a,b\n1,2\n", ["--column", "c"], "no column 'c'; columns: a, b"),
        ("a\n1\nx\n", ["--column", "a"], "data row 1 column 'a' has non-numeric value 'x'"),
        ("a,t_s\n1,0\n2,nan\n", ["--column", "a"], "data row 1 column 't_s' has non-numeric value 'nan'"),
        ("", ["--column", "a"], "empty file"),
    ],
)
def test_extract_errors_are_one_line(tmp_path, capsys, content, args, message):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    assert main(["extract", str(p), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and str(p) in err and err.count("\n") == 1


def test_unreadable_video_and_bad_config_are_one_line(tmp_path, capsys):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00" * 100)
    assert main(["replay", str(junk), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "junk.mp4" in err and err.count("\n") == 1
    assert main(["replay", str(tmp_path / "missing.mp4"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.mp4: no such file" in capsys.readouterr().err
    cfg = tmp_path / "c.toml"
    cfg.write_text("[models]\nencoder = 'dinov9'\n")
    assert main(["replay", str(junk), "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "encoder = 'dinov9' is not valid; choose one of 'lite', 'onnx'" in err
    cfg.write_text("[models]\nencoder = 'onnx'\nencoder_path = 'nowhere.onnx'\n")
    assert main(["replay", str(junk), "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    assert "nowhere.onnx" in capsys.readouterr().err


@pytest.mark.slow  # reads ../shared (absent on a plain clone)
def test_replay_on_real_rov_footage(tmp_path):
    """NOAA clip (shared/data): the real-video path gives finite, plausible values."""
    from pathlib import Path

    clip = Path(__file__).resolve().parents[2] / "shared" / "data" / "noaa-rov-clips" / "coral_trimmed.mp4"
    if not clip.is_file():
        pytest.skip(f"real footage not present at {clip}")
    cfg = config_from_dict({"extractor": {"warmup": 10}, "predictor": {"hidden": 64}})
    res = run_replay(clip, tmp_path, cfg, progress=False, baselines=("naive", "direct"))
    assert res.n_samples == 40
    with (tmp_path / "signals.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    s = np.array([[float(r[c]) for c in ("s_comp", "s_naive", "s_direct", "m_x", "m_y")] for r in rows])
    assert np.isfinite(s).all()
    assert (s[1:, :3] > 0).all()
    # the ROV passes the slope slowly: per-step global motion well under 5 % of the frame
    assert np.abs(s[:, 3:]).max() < 0.05


@pytest.mark.slow  # two replays
def test_one_replay_serves_every_surprise_mode(scene_change_video, tmp_path):
    """The prediction errors and affine motion do not depend on [surprise]: a paper-mode replay's
    columns, re-scored for the excess mode (what ``bench`` does with its cache), equal the
    excess-mode replay's streaming signals."""
    from dino_explorer.companion.config import config_from_dict
    from dino_explorer.companion.eval.inputs import load_signals, trigger_signals

    detector = {"paper": "paper", "excess": "region"}
    cfgs = {
        m: config_from_dict(
            {
                "surprise": {"detector": detector[m]},
                "extractor": {"warmup": 30},
                "predictor": {"hidden": 16, "naive": "on"},
            },
            env={},
        )
        for m in ("paper", "excess")
    }
    every = ("naive", "direct", "paper", "region")  # what bench's replay runs
    sig = {
        m: load_signals(
            run_replay(scene_change_video, tmp_path / m, c, progress=False, baselines=every).files["signals"]
        )
        for m, c in cfgs.items()
    }
    for col in ("raw_comp", "raw_naive", "raw_direct", "a_tx", "a_ty", "a_div", "a_curl"):
        np.testing.assert_array_equal(sig["paper"].column(col), sig["excess"].column(col))
    for col in ("raw_region", "raw_region_slow"):
        # the patch grid's float32 values come out a last bit apart when OpenCV runs on another
        # thread (the encoder runs one frame ahead on its own): equal to ~1e-7, not bit for bit
        np.testing.assert_allclose(sig["paper"].column(col), sig["excess"].column(col), rtol=1e-6)
        assert sig["paper"].column(col).max() > 0
    assert np.abs(sig["paper"].column("a_tx")).max() > 0  # the pan is in the affine motion
    np.testing.assert_array_equal(sig["paper"].column("s_comp"), sig["paper"].column("raw_comp"))
    rescored = trigger_signals(sig["paper"], cfgs["excess"], 10.0)
    for col in ("s_comp", "s_naive", "s_direct"):
        # the CSV keeps 9 significant digits
        np.testing.assert_allclose(rescored.column(col), sig["excess"].column(col), rtol=1e-6)
