"""Camera and inputs on a bad day: "back" only with a frame, growing back-off, unusable sources
are error exits, and one-line errors (or a stated warning) for bad configs, paths, CSVs, rates
and truncated videos."""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion import cli
from dino_explorer.companion.camera import Camera
from dino_explorer.companion.config import CameraConfig
from dino_explorer.companion.errors import RetryableError, UserError
from tests.daemon_support import FakeCap, make_video

ROOT = Path(__file__).resolve().parent.parent


def _run_camera(monkeypatch, cfg: CameraConfig, opens: list, until) -> tuple[Camera, list[float], list[int]]:
    cam = Camera(cfg)
    waits: list[float] = []
    real_wait = cam._stop.wait
    monkeypatch.setattr(cam, "_open", lambda: opens.pop(0) if opens else FakeCap(0))
    monkeypatch.setattr(cam._stop, "wait", lambda t=None: (waits.append(t), real_wait(0))[1])
    cam.start()
    frames: list[int] = []
    end = time.monotonic() + 10
    while not until(cam, waits, frames) and time.monotonic() < end:
        f = cam.get(0.01)
        if f is not None:
            frames.append(f.index)
    cam.stop()
    return cam, waits, frames


def test_a_stream_that_opens_but_sends_nothing_is_not_back(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = CameraConfig(
        source="rtsp://127.0.0.1:1/x",
        queue_size=16,
        reconnect_min_s=0.01,
        reconnect_max_s=0.08,
        first_frame_timeout_s=0,
    )
    opens = [FakeCap(2)] + [FakeCap(0)] * 6 + [FakeCap(10**9)]  # frames, a dead stream that still "opens", frames
    cam, waits, frames = _run_camera(monkeypatch, cfg, opens, lambda c, w, f: len(f) == 5)
    assert len(frames) == 5 and frames == sorted(frames)  # live: a full queue drops the oldest
    kinds = [k for k, _t in cam.events()]
    assert kinds == ["drop", "back"]  # one drop for the outage, back with the first new frame
    # back-off grows while the stream opens without frames (isOpened() is not "back")
    assert waits[:7] == [0.01, 0.02, 0.04, 0.08, 0.08, 0.08, 0.08]


def test_live_source_without_a_first_frame_is_a_retryable_error(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = CameraConfig(source="/dev/video9", reconnect_min_s=0.01, reconnect_max_s=0.02, first_frame_timeout_s=0.05)
    cam, _w, frames = _run_camera(monkeypatch, cfg, [], lambda c, w, f: c._finished.is_set())
    assert frames == [] and not cam.finished  # an error, not an end of the source
    with pytest.raises(RetryableError, match="no frame within 0.05 s"):
        cam.check()
    assert RetryableError.exit_code == 1 and issubclass(RetryableError, UserError)


def test_error_in_the_camera_thread_is_never_an_end(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The race of the old exit 0: the thread ends with an error; finished must not say 'ended'."""
    bad = tmp_path / "notavideo.mp4"
    bad.write_text("hello\n")
    cam = Camera(CameraConfig(source=str(bad), realtime=False))
    cam.start()
    cam._thread.join(10)
    assert cam._finished.is_set() and not cam.finished
    with pytest.raises(UserError, match="cannot be opened as a video"):
        cam.check()


def _cli(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    rc = cli.main(args)
    return rc, capsys.readouterr().err.strip()


def _daemon_toml(tmp_path: Path, extra: str) -> Path:
    p = tmp_path / "c.toml"
    clips = "" if "[clips]" in extra else "[clips]\nhttp_enabled = false\n"
    state = "" if "[state]" in extra else "[state]\ndir = '{state}'\n"
    text = extra + f"\n[mavlink]\nenabled = false\n[uplink]\nenabled = false\n{clips}{state}"
    p.write_text(text.replace("{state}", str(tmp_path / "state")))
    return p


@pytest.mark.parametrize(
    "toml, must",
    [
        ("[extractor]\ntau_min = inf", ["tau_min", "inf", "finite"]),
        ("[extractor]\nalpha = nan", ["alpha", "nan", "finite"]),
        ("[state]\ndir = '{state}'\nevent_log = '.'", ["event_log", "'.'", "file"]),
        ("[state]\ndir = '{state}'\nevent_log = 'logs/'", ["event_log", "file"]),
        ("[camera]\nreconnect_min_s = 20.0\nreconnect_max_s = 5.0", ["reconnect_min_s", "reconnect_max_s", "larger"]),
        (
            (
                "[clips]\nhttp_enabled = true\nhttp_bind = '127.0.0.1'\nhttp_port = 0\nhttp_token = 'short'\n"
                "[camera]\nsource = '{video}'"
            ),
            ["http_token", "16-128"],
        ),
    ],
)
def test_bad_config_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture, toml: str, must: list[str]
) -> None:
    video = make_video(tmp_path / "v.mp4", seconds=1.0, fps=10)
    conf = _daemon_toml(tmp_path, toml.replace("{video}", str(video)))
    rc, err = _cli(["run", "--config", str(conf)], capsys)
    assert rc == 2 and len(err.splitlines()) == 1, err
    for word in must:
        assert word in err, (word, err)


@pytest.mark.parametrize("content", [b"hello\n", b"\x00\x01" * 5000, b""])
def test_camera_file_that_is_not_a_video_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture, content: bytes
) -> None:
    bad = tmp_path / "cam.mp4"
    bad.write_bytes(content)
    rc, err = _cli(["run", "--config", str(_daemon_toml(tmp_path, f"[camera]\nsource = '{bad}'"))], capsys)
    assert rc == 2, err
    last = err.splitlines()[-1]
    assert last.startswith("dino-explorer: error:") and "cam.mp4" in last and "video" in last
    assert "Traceback" not in err


@pytest.mark.integration
def test_dead_sdp_stream_is_an_error_exit_1_never_back(tmp_path: Path) -> None:
    """The issue's case: an .sdp source whose stream is dead. It opens; no frame comes."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sdp = tmp_path / "dead.sdp"
    sdp.write_text(
        f"v=0\no=- 0 0 IN IP4 127.0.0.1\ns=x\nc=IN IP4 127.0.0.1\nt=0 0\n"
        f"m=video {port} RTP/AVP 96\na=rtpmap:96 H264/90000\n"
    )
    conf = _daemon_toml(
        tmp_path,
        f"[camera]\nsource = '{sdp}'\nfirst_frame_timeout_s = 2.0\nreconnect_min_s = 0.2\nstall_timeout_s = 0.5",
    )
    proc = subprocess.run(
        [sys.executable, "-c", "from dino_explorer.companion.cli import entry; entry()", "run", "--config", str(conf)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1, proc.stderr
    assert "is back" not in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("dino-explorer: error: [camera].source")
    assert "no frame within 2 s" in proc.stderr


def test_replay_and_extract_inputs_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    video = make_video(tmp_path / "v.mp4", seconds=1.0, fps=10)
    binary = tmp_path / "bin.csv"
    binary.write_bytes(bytes(range(256)) * 20)
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"a,b\n1,\x002\n")
    ok = tmp_path / "ok.csv"
    ok.write_text("a\n1\n2\n")
    cases = [
        (["replay", str(video), "--out", "/proc/x", "--no-progress"], ["--out", "/proc/x", "cannot be written"]),
        (["replay", str(video), "--out", str(tmp_path / "o"), "--rate", "inf", "--no-progress"], ["--rate", "inf"]),
        (["replay", str(video), "--out", str(tmp_path / "o"), "--rate", "nan", "--no-progress"], ["--rate", "nan"]),
        (["extract", str(binary), "--column", "a"], ["bin.csv", "not a UTF-8 text CSV"]),
        (["extract", str(nul), "--column", "b"], ["nul.csv", "non-numeric value"]),
        (["extract", str(ok), "--column", "a", "--rate", "inf"], ["--rate", "finite"]),
        (["extract", str(ok), "--column", "a", "--rate", "nan"], ["--rate", "finite"]),
        (["extract", str(ok), "--column", "a", "--tau-min", "inf"], ["--tau-min", "finite"]),
    ]
    for args, must in cases:
        rc, err = _cli(args, capsys)
        assert rc == 2 and len(err.splitlines()) == 1, (args, err)
        for word in must:
            assert word in err, (args, word, err)


def _faststart_mp4(path: Path, frames: int = 90, fps: int = 15) -> Path:
    rng = np.random.default_rng(0)
    with av.open(str(path), "w", format="mp4", options={"movflags": "faststart"}) as out:
        st = out.add_stream("libx264", rate=Fraction(fps))
        st.width, st.height, st.pix_fmt = 96, 64, "yuv420p"
        st.options = {"preset": "ultrafast"}
        for _ in range(frames):  # noise: every frame is big, so half the bytes ~ half the frames
            for p in st.encode(av.VideoFrame.from_ndarray(rng.integers(0, 255, (64, 96, 3), np.uint8), format="rgb24")):
                out.mux(p)
        for p in st.encode(None):
            out.mux(p)
    return path


def test_truncated_mp4_gives_what_decodes_with_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from dino_explorer.companion.video import iter_frames, probe

    full = _faststart_mp4(tmp_path / "full.mp4")
    half = tmp_path / "half.mp4"
    data = full.read_bytes()
    half.write_bytes(data[: len(data) // 2])
    assert probe(half).n_frames == 90  # the container still promises all of them
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.video"):
        n_full = sum(1 for _ in iter_frames(full))
        assert not caplog.records
        n_half = sum(1 for _ in iter_frames(half))
    assert n_full == 90 and 20 < n_half < 70
    (msg,) = [r.getMessage() for r in caplog.records]
    assert f"only {n_half} frames" in msg and "of the 90 frames the container lists" in msg


@pytest.mark.slow
def test_truncated_mp4_replay_states_the_warning(tmp_path: Path) -> None:
    full = _faststart_mp4(tmp_path / "full.mp4")
    half = tmp_path / "half.mp4"
    half.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "from dino_explorer.companion.cli import entry; entry()",
            "replay",
            str(half),
            "--out",
            str(tmp_path / "out"),
            "--no-progress",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "decoded of the 90 frames the container lists" in proc.stderr and "Traceback" not in proc.stderr
    assert (tmp_path / "out" / "signals.csv").exists()


def test_a_config_file_that_is_not_utf8_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    conf = tmp_path / "latin1.toml"
    conf.write_bytes(b"[camera]\nsource = '/dev/video0'\n# caf\xe9 on the second dive\n")
    rc, err = _cli(["run", "--config", str(conf)], capsys)
    assert rc == 2 and len(err.splitlines()) == 1, err  # the probe saw a 21-line traceback, exit 1
    assert "latin1.toml" in err and "UTF-8" in err and "0xe9" in err and "line 3" in err


def test_an_unknown_environment_override_is_an_error_like_an_unknown_key(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dino_explorer.companion.config import config_from_dict

    with pytest.raises(
        UserError, match="DINO_EXPLORER_ANALYSIS_RATEHZ: unknown key; did you mean DINO_EXPLORER_ANALYSIS_RATE_HZ"
    ):
        config_from_dict({}, env={"DINO_EXPLORER_ANALYSIS_RATEHZ": "5"})
    with pytest.raises(UserError, match="DINO_EXPLORER_SOURCE: unknown key"):
        config_from_dict({}, env={"DINO_EXPLORER_SOURCE": "x"})  # Config.source is not a key
    cfg = config_from_dict(
        {},
        env={
            "DINO_EXPLORER_ANALYSIS_RATE_HZ": "5",
            "DINO_EXPLORER_ARDUSUB": "/x",
            "DINO_EXPLORER_SURPRISE_REGION_ROWS": "2",
            "OTHER_RATEHZ": "1",
        },
    )
    assert cfg.analysis.rate_hz == 5.0 and cfg.surprise.region.rows == 2
    monkeypatch.setenv("DINO_EXPLORER_ANALYSIS_RATEHZ", "5")  # and the daemon's exit: 2, one line
    conf = _daemon_toml(tmp_path, "")
    rc, err = _cli(["run", "--config", str(conf)], capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and "DINO_EXPLORER_ANALYSIS_RATEHZ" in err, err
