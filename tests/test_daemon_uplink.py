"""Uplink: rate policy and ledger (pure, hand-computed), RTP decoded by ffmpeg from the SDP,
event clips, ring buffer, HTTP clip server."""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion.daemon import Daemon
from dino_explorer.companion.uplink.clips import ClipWriter, enforce_retention
from dino_explorer.companion.uplink.h264 import H264Encoder
from dino_explorer.companion.uplink.http import ClipServer
from dino_explorer.companion.uplink.policy import UplinkPolicy
from dino_explorer.companion.uplink.ring import FrameRing
from dino_explorer.companion.uplink.rtp import RtpH264Sender
from tests.daemon_support import ListSource, daemon_config, make_video, video_frames, wait_analysis
from tests.ports import free_udp_port, udp_bound
from tests.waiting import pace, wait_until

FFMPEG = shutil.which("ffmpeg")


def test_policy_base_rate_and_windows_hand_computed() -> None:
    # 10 FPS camera, 1 FPS base, +-0.3 s windows.
    p = UplinkPolicy(base_fps=1.0, window_s=0.3)
    sent = [p.on_frame(i, i / 10) for i in range(25)]
    assert [i for i, s in enumerate(sent) if s] == [0, 10, 20]
    # trigger at t*=2.2 confirmed at t=2.4: past frames in [1.9, 2.5] not yet sent: 19, 21..24
    owed = p.on_trigger(2.2)
    assert owed == [19, 21, 22, 23, 24]
    # ahead: frames up to 2.5 go live, then only the base rate
    more = [p.on_frame(i, i / 10) for i in range(25, 40)]
    assert [25 + i for i, s in enumerate(more) if s] == [25, 30]
    led = p.ledger()
    assert (led.captured, led.live, led.clip) == (40, 5, 5)
    assert led.bsr == pytest.approx(1 - 10 / 40)


def test_policy_counts_each_frame_once_with_overlapping_triggers() -> None:
    p = UplinkPolicy(base_fps=1.0, window_s=0.5)
    for i in range(30):
        p.on_frame(i, i / 10)
    a = p.on_trigger(2.0)  # [1.5, 2.5] -> 15..25 except base frame 20
    b = p.on_trigger(2.4)  # [1.9, 2.9] -> only 26..29 are new
    assert a == [i for i in range(15, 26) if i != 20] and b == [26, 27, 28, 29]
    assert p.ledger().sent == 3 + 10 + 4


def test_policy_without_clips_counts_only_live_frames() -> None:
    p = UplinkPolicy(base_fps=1.0, window_s=0.3)
    for i in range(25):
        p.on_frame(i, i / 10)
    assert p.on_trigger(2.2, replay_past=False) == []
    assert [i for i in range(25, 30) if p.on_frame(i, i / 10)] == [25]  # 2.5 is still inside
    assert (p.ledger().live, p.ledger().clip) == (4, 0)


def test_clip_confirmed_after_its_window_comes_from_the_raw_ring_and_decodes(tmp_path: Path) -> None:
    ring = FrameRing(capacity_s=3.0, max_bytes=10**9)
    rng = np.random.default_rng(0)
    for i in range(50):  # 5 s; the ring keeps the last 3 s
        ring.add(i, i / 10, rng.integers(0, 255, (48, 64, 3), np.uint8))
    w = ClipWriter(tmp_path / "clips", 64, 48, 10.0, 0.5, 10, 10**9, lambda: H264Encoder(64, 48, 10.0, 500_000))
    late = w.schedule(0, 3.75, ring, last_index=49)  # [3.25, 4.25]: frames 33..42, all past
    gone = w.schedule(1, 0.5, ring, last_index=49)  # [0, 1]: no longer in the ring: no clip
    assert gone is None and late is not None
    assert not w.wants(50, 5.0)  # no frame to come is in the window
    assert w.poll(4.9, b"") == []  # the part after t* is not encoded yet (33..37 are: before t*)
    assert w.work(100) == 5
    assert w.poll(4.9, H264Encoder(64, 48, 10.0, 500_000).extradata) == [late]
    with av.open(str(late)) as c:
        assert sum(1 for _ in c.decode(video=0)) == 10
    assert w.pending == [] and sorted(p.name for p in late.parent.iterdir()) == [late.name]  # segments gone


def test_clip_retention_by_count_and_bytes(tmp_path: Path) -> None:
    for i in range(5):
        (tmp_path / f"event_{i:06d}.mp4").write_bytes(b"x" * 100)
    assert [p.name for p in enforce_retention(tmp_path, 3, 10**9)] == ["event_000000.mp4", "event_000001.mp4"]
    assert [p.name for p in enforce_retention(tmp_path, 10, 150)] == ["event_000002.mp4", "event_000003.mp4"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["event_000004.mp4"]


def test_clip_server_serves_clip_dir_only(tmp_path: Path) -> None:
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "event_000000.mp4").write_bytes(b"clip")
    (tmp_path / "secret.txt").write_text("no")
    srv = ClipServer(clips, "127.0.0.1", 0)
    srv.start()
    try:
        with urllib.request.urlopen(srv.url_for("event_000000.mp4"), timeout=5) as r:
            assert r.read() == b"clip"
        for bad in ("../secret.txt", "", "%2e%2e/secret.txt"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(srv.base_url + bad, timeout=5)
            assert e.value.code in (403, 404)
            e.value.close()  # an HTTPError holds the response (and its socket) open
        req = urllib.request.Request(srv.url_for("event_000000.mp4"), data=b"x", method="POST")
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=5)
        assert e.value.code == 501
        e.value.close()
    finally:
        srv.stop()


def _ffmpeg_receiver(sdp: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [
            FFMPEG,
            "-hide_banner",
            "-loglevel",
            "error",
            "-threads",
            "1",
            "-reorder_queue_size",
            "0",
            "-analyzeduration",
            "100000",
            "-probesize",
            "32",
            "-protocol_whitelist",
            "file,rtp,udp",
            "-i",
            str(sdp),
            "-f",
            "framecrc",
            "-",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )


def _decoded(proc: subprocess.Popen) -> int:
    """Pictures ffmpeg decoded; it ends at the sender's RTCP BYE (a SIGINT would leave it
    waiting ~10 s on its idle UDP input)."""
    try:
        out, _err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.send_signal(2)
        out, _err = proc.communicate(timeout=20)
    return sum(1 for line in out.decode().splitlines() if line and not line.startswith("#"))


@pytest.mark.skipif(FFMPEG is None, reason="ffmpeg (Debian package) is not installed")
@pytest.mark.integration
def test_rtp_sender_decoded_by_ffmpeg(tmp_path: Path) -> None:
    port = free_udp_port()
    sdp = tmp_path / "x.sdp"
    sender = RtpH264Sender("127.0.0.1", port, 64, 48, 10.0, sdp_path=sdp)
    proc = _ffmpeg_receiver(sdp)
    wait_until(lambda: udp_bound(port) or proc.poll() is not None, 20.0, "ffmpeg listening on the RTP port")
    for i in range(20):
        sender.send(np.full((48, 64, 3), i * 10, np.uint8), i / 10)
        pace(0.01)  # ffmpeg reads what loopback's small UDP buffer holds
    sender.close()
    assert _decoded(proc) == 20 == sender.frames_sent


@pytest.mark.skipif(FFMPEG is None, reason="ffmpeg (Debian package) is not installed")
@pytest.mark.integration
def test_daemon_uplink_decoded_frames_match_ledger(tmp_path: Path) -> None:
    port = free_udp_port()
    video = make_video(tmp_path / "dive.mp4", seconds=8.0, fps=15, change_every_s=2.0)
    cfg = daemon_config(tmp_path, video, uplink={"enabled": True, "port": port, "window_s": 1.0})
    frames = video_frames(video)
    daemon = Daemon(cfg, ListSource(frames, fps=15))
    stop = threading.Event()
    rc: dict = {}
    th = threading.Thread(target=lambda: rc.update(rc=daemon.run(stop)), daemon=True)
    th.start()
    sdp = tmp_path / "state" / "uplink.sdp"
    wait_until(sdp.exists, 20.0, "the uplink's SDP file")
    proc = _ffmpeg_receiver(sdp)
    wait_until(lambda: udp_bound(port) or proc.poll() is not None, 20.0, "ffmpeg listening on the RTP port")
    src = daemon.services.camera
    src.release.set()
    wait_until(lambda: src.delivered >= len(frames), 60.0, "every frame delivered")
    wait_analysis(daemon)
    events = daemon.services.events
    wait_until(
        lambda: events.count <= 1 or any(Path(r.clip).exists() for r in events.iter_records()),
        20.0,
        "a trigger's clip written",
    )
    served = 0
    for rec in daemon.services.events.iter_records():  # clips already written are served at their file_url
        if Path(rec.clip).exists():
            with urllib.request.urlopen(rec.file_url, timeout=5) as r:
                assert r.read() == Path(rec.clip).read_bytes()
            served += 1
    stop.set()
    th.join(15)
    assert rc.get("rc") == 0
    led = daemon.services.video.ledger()
    decoded = _decoded(proc)
    assert led.captured == len(frames)
    assert decoded == led.live, f"ffmpeg decoded {decoded}, ledger says {led.live} live"
    n = daemon.services.events.count
    assert n >= 1 and led.clip > 0
    assert 0.0 < led.bsr < 1.0
    # every trigger has a clip that decodes and covers its window at the full rate
    for rec in daemon.services.events.iter_records():
        with av.open(rec.clip) as c:
            got = sum(1 for _ in c.decode(video=0))
        assert got >= int(2 * 1.0 * 15) - 1, f"clip {rec.clip} has only {got} frames"
    assert served >= 1 or n == 1


def test_live_ledger_bsr_agrees_with_replay_bsr(tmp_path: Path) -> None:
    """docs/design.md: the live, counted BSR equals the replay BSR (eval.metrics) on the same footage."""
    from dino_explorer.companion.eval.metrics import bandwidth

    fps = 15
    video = make_video(tmp_path / "dive.mp4", seconds=8.0, fps=fps, change_every_s=2.0)
    frames = video_frames(video)  # stamped with the file's times k / fps
    cfg = daemon_config(tmp_path, video, uplink={"window_s": 1.0, "base_fps": 1.0})
    src = ListSource(frames, fps=fps)
    src.release.set()
    daemon = Daemon(cfg, src)
    stop = threading.Event()
    th = threading.Thread(target=lambda: daemon.run(stop), daemon=True)
    th.start()
    wait_until(lambda: src.delivered >= len(frames), 60.0, "every frame delivered")
    wait_analysis(daemon)
    stop.set()
    th.join(15)
    triggers = [r.t_s for r in daemon.services.events.iter_records()]
    assert triggers, "the scene changes should trigger"
    led = daemon.services.video.ledger()
    ref = bandwidth(len(frames) / fps, triggers, camera_fps=fps, base_fps=1.0, window_s=1.0)
    assert (led.captured, led.sent) == (ref.n_raw, ref.n_tx)
    assert led.bsr == pytest.approx(ref.bsr, abs=1e-12)


@pytest.mark.integration
def test_camera_reads_rtp_stream_from_sdp(tmp_path: Path) -> None:
    """The camera opens an .sdp (RTP/H.264 over UDP, as a simulator or a BlueOS stream sends)."""
    from dino_explorer.companion.camera import Camera
    from dino_explorer.companion.config import CameraConfig

    port = free_udp_port()
    sdp = tmp_path / "cam.sdp"
    sender = RtpH264Sender("127.0.0.1", port, 96, 64, 15.0, sdp_path=sdp)
    stop = threading.Event()

    def pump() -> None:
        i = 0
        while not stop.is_set():
            img = np.zeros((64, 96, 3), np.uint8)
            img[..., 0] = 200  # red: checks the BGR -> RGB conversion
            img[:, i % 96] = 255
            sender.send(img, i / 15)
            i += 1
            pace(1 / 15)  # a 15 fps stream

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    cam = Camera(CameraConfig(source=str(sdp), stall_timeout_s=0.5, reconnect_min_s=0.2))
    cam.start()
    got = []
    end = time.monotonic() + 20
    try:
        while time.monotonic() < end and len(got) < 10:
            f = cam.get(0.2)
            if f is not None:
                got.append(f)
        stop.set()  # the stream dies: a bounded read turns that into a reported drop
        th.join(2)
        drops: list = []
        end = time.monotonic() + 10
        while not drops and time.monotonic() < end:
            cam.get(0.1)
            drops = [t for k, t in cam.events() if k == "drop"]
        assert drops, "a dead RTP stream must be reported as a camera drop"
    finally:
        t0 = time.monotonic()
        worker = cam._thread
        cam.stop(timeout_s=12.0)
        stop.set()
        th.join(2)
        sender.close()
    assert time.monotonic() - t0 < 12.0 and worker is not None and not worker.is_alive()
    cam.check()
    assert len(got) == 10 and got[0].rgb.shape == (64, 96, 3)
    r, g, b = got[-1].rgb[..., 0].mean(), got[-1].rgb[..., 1].mean(), got[-1].rgb[..., 2].mean()
    assert r > 150 and g < 60 and b < 60
    assert all(b.t_s > a.t_s for a, b in zip(got, got[1:]))
