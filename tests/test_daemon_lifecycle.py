"""sd_notify against a real unix datagram socket, signals, shutdown, the systemd unit, CLI errors."""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from dino_explorer.companion import cli
from dino_explorer.companion.daemon import WATCHDOG_PERIOD_S, Daemon
from dino_explorer.companion.sdnotify import Notifier
from dino_explorer.companion.stop_signals import SignalCapture
from tests.daemon_support import ListSource, daemon_config, make_video, video_frames
from tests.waiting import holds, wait_until

ROOT = Path(__file__).resolve().parent.parent
UNIT = ROOT / "systemd" / "dino-explorer.service"


class NotifySocket:
    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            for line in data.decode().splitlines():
                self.got.append((time.monotonic(), line))

    def lines(self, prefix: str) -> list[tuple[float, str]]:
        return [(t, s) for t, s in self.got if s.startswith(prefix)]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


def test_fallback_notifier_writes_datagrams(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sock = NotifySocket(tmp_path / "n.sock")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "n.sock"))
    try:
        n = Notifier(use_systemd_python=False)
        assert n.backend == "socket"
        assert n.ready("fps=0") and n.watchdog() and n.stopping()
        wait_until(lambda: len(sock.got) >= 4, 5.0, "four notify lines")
        assert [s for _t, s in sock.got] == ["READY=1", "STATUS=fps=0", "WATCHDOG=1", "STOPPING=1"]
    finally:
        sock.close()
    monkeypatch.delenv("NOTIFY_SOCKET")
    assert Notifier(use_systemd_python=False).watchdog() is False  # outside systemd: no-op


@pytest.mark.integration
def test_sd_notify_ready_watchdog_stall_and_sigterm(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sock = NotifySocket(tmp_path / "notify.sock")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify.sock"))
    video = make_video(tmp_path / "v.mp4", seconds=3.0, fps=10)
    frames = video_frames(video)
    cfg = daemon_config(tmp_path, video, camera={"stall_timeout_s": 0.3}, mavlink={"status_hz": 4.0})
    src = ListSource(frames, fps=10, realtime=True)
    daemon = Daemon(cfg, src)
    src.clock = daemon.clock
    rc: dict = {}
    th = threading.Thread(target=lambda: rc.update(rc=daemon.run()), daemon=True)
    try:
        th.start()
        assert wait_until(lambda: sock.lines("READY=1"), 30.0), "no READY=1"
        # a ping is due at once when a frame is processed, then every WATCHDOG_PERIOD_S
        holds(lambda: not sock.lines("WATCHDOG=1"), WATCHDOG_PERIOD_S / 2, "no ping before any frame")
        assert not sock.lines("WATCHDOG=1"), "watchdog pinged before any frame was processed"
        t_release = time.monotonic()
        src.release.set()  # ~3 s of frames, then the source stalls
        wait_until(lambda: src.delivered >= len(frames), 30.0, "every frame delivered")
        t_stall = time.monotonic()
        # a daemon that kept pinging while stalled would ping within one period of its last ping
        holds(
            lambda: all(t <= t_stall + 0.3 for t, _ in sock.lines("WATCHDOG=1")),
            1.5 * WATCHDOG_PERIOD_S,
            "no WATCHDOG=1 once the frames stop",
        )
        pings = [t for t, _ in sock.lines("WATCHDOG=1")]
        assert len(pings) >= 2 and all(t_release <= t <= t_stall + 0.3 for t in pings), (
            "WATCHDOG=1 must come only while frames are processed"
        )
        status = [s for _t, s in sock.lines("STATUS=")]
        assert any("fps=" in s and "triggers=" in s and "bsr=" in s and "link=disabled" in s for s in status)
        t_sig = time.monotonic()
        SignalCapture(daemon.stop_event).handle(signal.SIGTERM)  # what the installed handler does
        th.join(10)
        assert not th.is_alive() and rc.get("rc") == 0
        assert time.monotonic() - t_sig < cfg.state.shutdown_timeout_s
        assert wait_until(lambda: sock.lines("STOPPING=1"), 5.0)
        assert sock.lines("READY=1")[0][0] < sock.lines("STOPPING=1")[0][0]
    finally:
        daemon.stop_event.set()
        th.join(5)
        sock.close()


def test_file_camera_end_stops_daemon_with_exit_0(tmp_path: Path) -> None:
    video = make_video(tmp_path / "v.mp4", seconds=2.0, fps=10)
    cfg = daemon_config(tmp_path, video)
    d = Daemon(cfg)
    assert d.run() == 0
    led = d.services.video.ledger()
    assert d.frames == 20 and led is not None and led.captured == 20
    assert "naive" not in d.services.engine.baselines  # [predictor] naive = "auto": off in the daemon


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_unit_verifies() -> None:
    proc = subprocess.run(["systemd-analyze", "verify", str(UNIT)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "dino-explorer" in ln]
    assert proc.returncode == 0 and not problems, proc.stdout + proc.stderr
    text = UNIT.read_text()
    for key in (
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "StateDirectory=",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "PrivateTmp=yes",
        "SupplementaryGroups=video dialout",
    ):
        assert key in text, key


def _cli(tmp_path: Path, capsys: pytest.CaptureFixture, toml: str) -> tuple[int, str]:
    path = tmp_path / "c.toml"
    path.write_text(toml)
    rc = cli.main(["run", "--config", str(path)])
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize(
    "toml, must",
    [
        ("[camera]\nsorce = '0'\n", ["sorce", "valid keys", "source"]),
        ("[mavlink]\nbaud = 'fast'\n", ["mavlink", "baud", "'fast'", "integer"]),
        ("[uplink]\nport = 70000\n", ["uplink", "port", "70000", "out of range"]),
        ("[mavlink]\nconnection = 'udp:1.2.3.4'\n", ["connection", "udp:1.2.3.4", "udpin"]),
        ("[logging]\nlevel = 'loud'\n", ["level", "'loud'", "'debug'"]),
    ],
)
def test_config_errors_one_line_nonzero(
    tmp_path: Path, capsys: pytest.CaptureFixture, toml: str, must: list[str]
) -> None:
    state = tmp_path / "state"
    rc, err = _cli(tmp_path, capsys, toml + f"\n[state]\ndir = '{state}'\n")
    assert rc == 2 and len(err.splitlines()) == 1, err
    for word in must:
        assert word in err, (word, err)


def test_missing_model_file_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc, err = _cli(
        tmp_path,
        capsys,
        f"[models]\nencoder = 'onnx'\nencoder_path = '{tmp_path}/nope.onnx'\n"
        f"[state]\ndir = '{tmp_path}/state'\n[mavlink]\nenabled = false\n",
    )
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "encoder_path" in err and "nope.onnx" in err and "no such file" in err


def test_missing_camera_file_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc, err = _cli(
        tmp_path,
        capsys,
        f"[camera]\nsource = '{tmp_path}/gone.mp4'\n[state]\ndir = '{tmp_path}/state'\n[mavlink]\nenabled = false\n",
    )
    assert rc == 2 and len(err.splitlines()) == 1 and "gone.mp4" in err, err


@pytest.mark.integration
def test_cli_process_sigterm_exits_0(tmp_path: Path) -> None:
    """The real entry point in its own process: READY over NOTIFY_SOCKET, SIGTERM -> STOPPING, exit 0."""
    import os
    import sys

    video = make_video(tmp_path / "v.mp4", seconds=2.0, fps=10)
    conf = tmp_path / "c.toml"
    conf.write_text(
        f"[camera]\nsource = '{video}'\nloop = true\n"
        "[extractor]\nwarmup = 5\n[predictor]\nhidden = 16\nlayers = 1\nwindow = 5\n"
        "[mavlink]\nenabled = false\n[uplink]\nenabled = false\n"
        f"[clips]\nhttp_bind = '127.0.0.1'\nhttp_port = 0\n[state]\ndir = '{tmp_path / 'state'}'\n"
    )
    sock = NotifySocket(tmp_path / "notify.sock")
    env = {k: v for k, v in os.environ.items() if not k.startswith("DINO_EXPLORER_")}
    env["NOTIFY_SOCKET"] = str(tmp_path / "notify.sock")
    proc = subprocess.Popen(
        [sys.executable, "-c", "from dino_explorer.companion.cli import entry; entry()", "run", "--config", str(conf)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until(lambda: sock.lines("WATCHDOG=1") or proc.poll() is not None, 60.0, "WATCHDOG=1 or the exit")
        assert sock.lines("READY=1") and sock.lines("WATCHDOG=1"), proc.stderr.read() if proc.poll() else ""
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=15)
        err = proc.stderr.read()
        assert rc == 0, err
        assert "shutting down" in err and "stopped in" in err
        assert wait_until(lambda: sock.lines("STOPPING=1"), 5.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
