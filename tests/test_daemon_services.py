"""The daemon assembled from its services: same triggers as the replay, one lifecycle, signals."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from dino_explorer.companion.daemon import Daemon
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.replay import run_replay
from dino_explorer.companion.stop_signals import SECOND_SIGNAL_MIN_S, SignalCapture
from tests.daemon_support import ListSource, daemon_config, make_video, video_frames, wait_until

DAEMON_THREADS = ("analysis", "encoder", "camera", "mavlink-io", "clip-http")


def live_daemon_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name in DAEMON_THREADS and t.is_alive()]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["excess", "paper"])
def test_daemon_triggers_equal_the_replay_on_the_same_frames(tmp_path: Path, mode: str) -> None:
    """An independent path: the replay (batch extractor over the whole signal, its own frame
    loop) and the daemon (camera loop, worker, streaming extractor, announcer, event log)."""
    video = make_video(tmp_path / "v.mp4", seconds=12.0, fps=10, change_every_s=3.0)
    detector = "paper" if mode == "paper" else "region"
    cfg = daemon_config(
        tmp_path, video, predictor={"naive": "off"}, surprise={"detector": detector, "excess": {"refractory_sec": 1.0}}
    )
    expected = run_replay(video, tmp_path / "replay", cfg, progress=False).triggers["comp"]
    assert expected, "the video should trigger (scene changes at 3, 6, 9 s)"

    frames = video_frames(video)  # the replay's frame times, delivered without pacing
    src = ListSource(frames, fps=10, realtime=False)
    daemon = Daemon(cfg, src)
    stop = threading.Event()
    th = threading.Thread(target=daemon.run, args=(stop,), daemon=True)
    th.start()
    try:
        src.release.set()
        assert wait_until(lambda: src.delivered == len(frames), 60.0)
        assert wait_until(lambda: daemon.services.worker.idle, 60.0)
    finally:
        stop.set()  # the last results are taken and announced at shut-down
        th.join(30.0)
    assert not th.is_alive()
    log = EventLog(Path(cfg.state.dir) / cfg.state.event_log)
    got = list(log.iter_records())
    log.close()
    assert [(r.sample_index, r.t_s) for r in got] == [(t.index, t.t_s) for t in expected]
    # the float32 GRU's sums are not bit-stable across runs in one process: a daemon run after a
    # replay differs from one before it by ~5e-8 relative (measured, old and new daemon alike)
    assert [r.score for r in got] == pytest.approx([t.score for t in expected], rel=1e-6)
    assert [r.threshold for r in got] == pytest.approx([t.threshold for t in expected], rel=1e-6)
    assert [r.seq for r in got] == list(range(len(expected)))


def test_assembly_failure_closes_what_it_opened(tmp_path: Path) -> None:
    """The clip server's port is taken: assembly fails after the event log and the models, and
    leaves the event log unlocked (a second writer can open it) and no thread behind."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cfg = daemon_config(tmp_path, tmp_path / "none.mp4", clips={"http_port": port})
        with pytest.raises(UserError, match="cannot listen"):
            Daemon(cfg, ListSource([]))
    log = EventLog(Path(cfg.state.dir) / cfg.state.event_log, exclusive=True)  # raises when still locked
    log.close()
    assert live_daemon_threads() == []


def test_an_analysis_error_stops_every_thread_and_is_re_raised(tmp_path: Path) -> None:
    video = make_video(tmp_path / "v.mp4", seconds=2.0, fps=10)
    cfg = daemon_config(tmp_path, video, clips={"enabled": True, "http_enabled": True})
    src = ListSource(video_frames(video), fps=10)
    daemon = Daemon(cfg, src)

    def broken(*_args: object) -> None:
        raise RuntimeError("region score exploded")

    # the stage every configuration runs: the configured detector (the region score by default)
    daemon.services.engine.detector.step = broken  # type: ignore[method-assign]
    src.release.set()
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="region score exploded"):
        daemon.run(threading.Event())
    assert time.monotonic() - t0 < cfg.state.shutdown_timeout_s
    assert wait_until(lambda: live_daemon_threads() == [], 5.0), live_daemon_threads()
    # the event log was closed: another writer may open it now
    EventLog(Path(cfg.state.dir) / cfg.state.event_log, exclusive=True).close()


# ----------------------------------------------------------------------------- signals
def test_signal_capture_sets_the_flag_and_restores_the_handlers() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with SignalCapture() as sig:
        assert signal.getsignal(signal.SIGTERM) == sig.handle
        os.kill(os.getpid(), signal.SIGTERM)  # a real signal: Python runs the handler in this thread
        assert wait_until(sig.stop.is_set, 2.0)
        assert sig.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) == before


def test_second_signal_forces_exit(monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    from dino_explorer.companion import stop_signals

    now = [100.0]  # the handler's clock, moved by hand
    monkeypatch.setattr(stop_signals, "time", SimpleNamespace(monotonic=lambda: now[0]))
    exits: list[int] = []
    sig = SignalCapture(force_exit=exits.append)
    sig.handle(signal.SIGTERM)
    assert sig.stop.is_set() and exits == []
    sig.handle(signal.SIGTERM)  # the same request delivered twice (timeout(1) does that)
    assert exits == []
    now[0] += SECOND_SIGNAL_MIN_S - 0.01  # still within the window: the same request
    sig.handle(signal.SIGTERM)
    assert exits == []
    now[0] = 100.0 + SECOND_SIGNAL_MIN_S + 0.05
    sig.handle(signal.SIGINT)
    assert exits == [1]


def test_signal_capture_outside_the_main_thread_only_holds_the_flag() -> None:
    before = signal.getsignal(signal.SIGTERM)
    seen: list[object] = []

    def body() -> None:
        with SignalCapture() as sig:
            seen.append(signal.getsignal(signal.SIGTERM))
            sig.handle(signal.SIGTERM)
            seen.append(sig.stop.is_set())

    th = threading.Thread(target=body)
    th.start()
    th.join(5)
    assert seen == [before, True]
