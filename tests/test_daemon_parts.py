"""Pure parts of the daemon: event log, MAVLink encoders and command answers, telemetry, camera."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import (
    common as mav,  # MAVLINK20: set by dino_explorer.companion.mavlink (tests/conftest.py)
)

from dino_explorer.companion.announce import Announcer
from dino_explorer.companion.camera import Camera, classify
from dino_explorer.companion.config import CameraConfig
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eventlog import EventLog, EventRecord
from dino_explorer.companion.mavlink import messages
from dino_explorer.companion.mavlink.commands import CommandHandler, stream_requests
from dino_explorer.companion.mavlink.telemetry import AttitudeBuffer, euler_to_quaternion
from tests.daemon_support import FakeCap, make_video
from tests.waiting import pace


def rec(seq: int, **kw) -> EventRecord:
    base = dict(
        seq=seq,
        t_s=10.0 + seq,
        time_boot_ms=10_000 + 1000 * seq,
        time_utc_us=1_700_000_000_000_000,
        score=0.5,
        raw=0.6,
        threshold=0.25,
        sample_index=100 + seq,
        confirmed_t_s=10.1 + seq,
    )
    base.update(kw)
    return EventRecord(**base)


def roundtrip(msg, src: tuple[int, int] = (1, 192)):
    """Pack to MAVLink 2 bytes and parse them back (what a ground station sees)."""
    m = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    m.robust_parsing = False
    return m.decode(bytearray(msg.pack(m)))


# ----------------------------------------------------------------------------- event log
def test_event_log_sequence_continues_across_restarts(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    log = EventLog(path)
    assert log.next_seq == 0
    for i in range(3):
        log.append(rec(i))
    log.close()
    log2 = EventLog(path)
    assert log2.next_seq == 3 and log2.count == 3 and log2.get(1) == rec(1)
    log2.append(rec(3, q=(1.0, 0.0, 0.0, 0.0)))
    with pytest.raises(ValueError):
        log2.append(rec(7))
    log2.close()
    lines = path.read_text().splitlines()
    assert [json.loads(x)["seq"] for x in lines] == [0, 1, 2, 3]
    log3 = EventLog(path)
    assert log3.get(3).q == (1.0, 0.0, 0.0, 0.0)
    log3.close()


def test_event_log_cuts_torn_last_line_and_skips_damage(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    path.write_text(rec(0).to_json() + "\n" + rec(1).to_json()[:25])
    log = EventLog(path)
    assert log.next_seq == 2  # the torn #1 is retired, never reused
    log.close()
    assert path.read_text().splitlines()[0] == rec(0).to_json()  # torn bytes are gone
    path.write_text("garbage\n" + rec(0).to_json() + "\n")
    log = EventLog(path)
    assert (log.next_seq, log.damaged, log.get(0)) == (1, 1, rec(0))
    log.close()


def test_fsync_happens_before_the_trigger_is_announced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    order: list[str] = []
    real_fsync = os.fsync
    monkeypatch.setattr("dino_explorer.companion.eventlog.os.fsync", lambda fd: (order.append("fsync"), real_fsync(fd)))
    path = tmp_path / "events.jsonl"
    log = EventLog(path)
    order.clear()  # opening a new log fsyncs its directory

    def send(msg) -> None:
        on_disk = [json.loads(x)["seq"] for x in path.read_text().splitlines()]
        order.append(f"{msg.get_type()}:{on_disk}")

    Announcer(log, send).announce(rec(0))
    assert order == ["fsync", "STATUSTEXT:[0]", "CAMERA_IMAGE_CAPTURED:[0]"]
    log.close()


def test_the_trigger_path_opens_the_event_then_logs_then_announces(tmp_path) -> None:
    """Opening the uplink's window / scheduling the clip is a named step of the trigger path,
    before the durable line: the record carries the clip the video side returned for its seq."""
    from dino_explorer.companion.announce import EventClip
    from dino_explorer.companion.mavlink.telemetry import Position
    from dino_explorer.companion.surprise.extractor import Trigger

    path = tmp_path / "events.jsonl"
    log = EventLog(path)
    order: list[str] = []

    def open_event(seq: int, t_s: float) -> EventClip:
        order.append(f"open:{seq}@{t_s}:{len(path.read_text().splitlines())}")
        return EventClip(f"/clips/{seq}.mp4", f"http://h/{seq}.mp4")

    def send(msg) -> None:
        order.append(msg.get_type())

    pos = Position(lat=471000000, lon=82000000, alt_mm=-5000, relative_alt_mm=-3000, t_s=4.2)
    ann = Announcer(log, send, open_event=open_event, pose_at=lambda t: (None, pos), wall0=1000.0)
    rec = ann.trigger(Trigger(index=41, t_s=4.25, score=3.0, raw=2.5, threshold=2.0), confirmed_t=4.4)
    assert order == ["open:0@4.25:0", "STATUSTEXT", "CAMERA_IMAGE_CAPTURED"]
    assert (rec.seq, rec.clip, rec.file_url, rec.sample_index, rec.lat) == (
        0,
        "/clips/0.mp4",
        "http://h/0.mp4",
        41,
        471000000,
    )
    assert rec.time_utc_us == 1_004_250_000 and rec.time_boot_ms == 4250 and rec.confirmed_t_s == 4.4
    assert json.loads(path.read_text().splitlines()[0])["clip"] == "/clips/0.mp4"
    log.close()


# ----------------------------------------------------------------------------- encoders
def test_heartbeat_and_named_values() -> None:
    hb = roundtrip(messages.heartbeat())
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID)
    nv = roundtrip(messages.named_value_float("SURPRISE", 0.125, 4321))
    assert (nv.name, nv.value, nv.time_boot_ms) == ("SURPRISE", 0.125, 4321)
    assert roundtrip(messages.named_value_float("SURP_THR_TOO_LONG", 1.0, 0)).name == "SURP_THR_T"


def test_trigger_statustext_and_camera_image_captured() -> None:
    st = roundtrip(messages.trigger_statustext(rec(12)))
    assert st.severity == mav.MAV_SEVERITY_NOTICE and st.text == "DINO trigger #12 S=0.5 thr=0.25"
    assert roundtrip(messages.warning("DINO camera stalled")).severity == mav.MAV_SEVERITY_WARNING
    r = rec(
        5,
        lat=473977420,
        lon=85455940,
        alt_mm=-3000,
        relative_alt_mm=-3500,
        q=(0.5, 0.5, 0.5, 0.5),
        file_url="http://host:8090/event_000005.mp4",
    )
    c = roundtrip(messages.camera_image_captured(r))
    assert (c.image_index, c.capture_result, c.time_boot_ms, c.time_utc) == (5, 1, 15_000, 1_700_000_000_000_000)
    assert (c.lat, c.lon, c.alt, c.relative_alt) == (473977420, 85455940, -3000, -3500)
    assert list(c.q) == [0.5, 0.5, 0.5, 0.5] and c.file_url == "http://host:8090/event_000005.mp4"
    unknown = roundtrip(messages.camera_image_captured(rec(6)))
    assert (unknown.lat, unknown.lon) == (0, 0) and all(math.isnan(v) for v in unknown.q)


# ----------------------------------------------------------------------------- commands
def cmd(command: int, p1: float = 0, p2: float = 0, ts: int = 1, tc: int = 192):
    """A COMMAND_LONG from the GCS (255/190) as the daemon would parse it."""
    return roundtrip(mav.MAVLink_command_long_message(ts, tc, command, 0, p1, p2, 0, 0, 0, 0, 0), (255, 190))


def test_request_message_answers(tmp_path: Path) -> None:
    log = EventLog(tmp_path / "e.jsonl")
    for i in range(3):
        log.append(rec(i))
    h = CommandHandler(log, lambda: (1, 192), lambda: 777)
    ack, status = h.handle(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS))
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (
        512,
        mav.MAV_RESULT_ACCEPTED,
        255,
        190,
    )
    assert status.get_type() == "CAMERA_CAPTURE_STATUS" and status.image_count == 3
    ack, again = h.handle(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 1))
    assert ack.result == mav.MAV_RESULT_ACCEPTED and again.image_index == 1 and again.time_boot_ms == 11_000
    (denied,) = h.handle(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 9))
    assert denied.result == mav.MAV_RESULT_DENIED
    (unsup,) = h.handle(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION))
    assert unsup.result == mav.MAV_RESULT_UNSUPPORTED
    assert h.handle(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION, tc=0)) == []
    assert h.handle(cmd(mav.MAV_CMD_REQUEST_MESSAGE, 262, tc=1)) == []  # for the autopilot, not us
    assert h.handle(cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))[0].result == mav.MAV_RESULT_UNSUPPORTED
    log.close()


def test_stream_requests_set_message_interval() -> None:
    reqs = stream_requests(1, 1, {"ATTITUDE": 20.0, "GLOBAL_POSITION_INT": 2.0, "SERVO_OUTPUT_RAW": 0.0})
    assert [(r.command, int(r.param1), r.param2) for r in reqs] == [
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 50_000.0),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000.0),
    ]


# ----------------------------------------------------------------------------- telemetry
def test_rates_interpolated_and_scaled() -> None:
    buf = AttitudeBuffer(rate_scale_rad_s=2.0, max_gap_s=0.5)
    assert not buf.cue(1.0).valid and buf.cue(1.0).values.tolist() == [0, 0, 0]
    buf.push_attitude(1.0, 0, 0, 0, 0.2, -1.0, 6.0)
    buf.push_attitude(1.2, 0, 0, 0, 0.6, -1.0, 6.0)
    cue = buf.cue(1.05)  # a quarter of the way: 0.3 rad/s -> 0.15; -0.5; clipped to 1
    assert cue.valid and cue.values == pytest.approx([0.15, -0.5, 1.0])
    assert not buf.cue(2.0).valid  # 0.8 s from the last sample > max_gap


def test_quaternion_matches_scipy() -> None:
    from scipy.spatial.transform import Rotation

    for roll, pitch, yaw in [(0.1, -0.2, 0.3), (1.0, 0.5, -2.0), (0, 0, 0)]:
        x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        q = euler_to_quaternion(roll, pitch, yaw)
        assert q == pytest.approx((w, x, y, z), abs=1e-12) or q == pytest.approx((-w, -x, -y, -z), abs=1e-12)


# ----------------------------------------------------------------------------- camera
def test_file_camera_delivers_all_frames_rgb(tmp_path: Path) -> None:
    from dino_explorer.companion.video import iter_frames

    video = make_video(tmp_path / "v.mp4", seconds=1.0, fps=10)
    cam = Camera(CameraConfig(source=str(video), realtime=False, queue_size=2))
    cam.start()
    got = []
    while not cam.finished:
        f = cam.get(0.5)
        if f is not None:
            got.append(f)
    cam.stop()
    cam.check()
    ref = [rgb for _i, _t, rgb in iter_frames(video)]
    assert [f.index for f in got] == list(range(10)) and cam.fps == pytest.approx(10.0)
    assert np.diff([f.t_s for f in got]) == pytest.approx([0.1] * 9, abs=1e-3)
    # RGB order (PyAV's rgb24 decode is the independent reference)
    assert np.abs(got[3].rgb.astype(int) - ref[3].astype(int)).mean() < 3.0


def test_live_camera_drop_backoff_and_back(monkeypatch: pytest.MonkeyPatch) -> None:
    cam = Camera(CameraConfig(source="rtsp://127.0.0.1:1/x", queue_size=16, reconnect_min_s=0.01, reconnect_max_s=0.04))
    opens = [FakeCap(3), None, None, None, FakeCap(2)]
    waits: list[float] = []
    real_wait = cam._stop.wait
    monkeypatch.setattr(cam, "_open", lambda: opens.pop(0) if opens else None)
    monkeypatch.setattr(cam._stop, "wait", lambda t=None: (waits.append(t), real_wait(0))[1])
    cam.start()
    frames = []
    for _ in range(200):
        f = cam.get(0.01)
        if f is not None:
            frames.append(f.index)
        if len(frames) == 5:
            break
    cam.stop()
    assert frames == [0, 1, 2, 3, 4]
    kinds = [k for k, _t in cam.events()]
    assert kinds[:2] == ["drop", "back"]
    # back-off: 0.01 after the drop, doubling while the source stays away, capped at 0.04
    assert waits[:4] == [0.01, 0.02, 0.04, 0.04]


def test_camera_source_errors(tmp_path: Path) -> None:
    assert classify("0") == "device" and classify("/dev/video2") == "device"
    assert classify("rtsp://192.168.2.2:8554/cam") == "url"
    (tmp_path / "s.sdp").write_text("v=0\n")
    assert classify(str(tmp_path / "s.sdp")) == "sdp"
    with pytest.raises(UserError, match="nothing.mp4"):
        classify(str(tmp_path / "nothing.mp4"))


# ----------------------------------------------------------------------------- analysis worker
class SlowEngine:
    """Engine double: ``delay`` s per step; the encoder (used when overlapping) can fail too."""

    def __init__(self, delay: float, fail_at: int | None = None, encoder_fails_at: int | None = None) -> None:
        self.delay, self.fail_at, self.encoder_fails_at, self.seen, self.encoded = (
            delay,
            fail_at,
            encoder_fails_at,
            [],
            [],
        )

    def encode(self, rgb):
        if self.encoder_fails_at is not None and len(self.encoded) == self.encoder_fails_at:
            raise RuntimeError("encoder broke")
        self.encoded.append(rgb)
        return SimpleNamespace(pooled=rgb.reshape(-1)[:1])

    def step(self, rgb, t_s, telemetry=None):
        return self.step_encoded(rgb, None, 0.0, t_s, telemetry)

    def step_encoded(self, rgb, encoding, encode_s, t_s, telemetry=None):
        if self.fail_at is not None and len(self.seen) == self.fail_at:
            raise RuntimeError("engine broke")
        pace(self.delay)  # what a real step costs: the worker falls behind the frames
        self.seen.append(t_s)
        return SimpleNamespace(t_s=t_s, telemetry=telemetry, encoded=encoding, timings={})


@pytest.mark.parametrize("overlap", [False, True])
def test_analysis_worker_keeps_newest_frame_when_behind(overlap: bool) -> None:
    from dino_explorer.companion.analysis_worker import AnalysisWorker

    eng = SlowEngine(0.05)
    w = AnalysisWorker(eng, lambda t: np.array([t]), block=False, overlap=overlap)
    w.start()
    for i in range(20):
        w.submit(i * 0.01, np.zeros((2, 2, 3), np.uint8))
    w.drain(5.0)
    res = w.results()
    w.stop(2.0)
    assert w.skipped > 0 and len(res) + w.skipped == 20
    assert eng.seen[-1] == pytest.approx(0.19)  # the newest frame is never the one dropped
    assert eng.seen == sorted(eng.seen) and res[0].telemetry[0] == res[0].t_s
    assert all((r.encoded is not None) == overlap for r in res)  # encoded ahead only when overlapping


@pytest.mark.parametrize("overlap", [False, True])
def test_analysis_worker_blocking_processes_all_and_reraises(overlap: bool) -> None:
    from dino_explorer.companion.analysis_worker import AnalysisWorker

    w = AnalysisWorker(SlowEngine(0.001), lambda t: None, block=True, overlap=overlap)
    w.start()
    for i in range(30):
        w.submit(i * 0.1, np.zeros((2, 2, 3), np.uint8))
    w.drain(5.0)
    assert [r.t_s for r in w.results()] == pytest.approx([i * 0.1 for i in range(30)]) and w.skipped == 0
    assert w.idle
    w.stop(2.0)
    failing = [SlowEngine(0.0, fail_at=2)] + ([SlowEngine(0.0, encoder_fails_at=2)] if overlap else [])
    for eng in failing:
        bad = AnalysisWorker(eng, lambda t: None, block=True, overlap=overlap)
        bad.start()
        for i in range(4):
            bad.submit(float(i), np.zeros((2, 2, 3), np.uint8))
        bad.drain(2.0)
        with pytest.raises(RuntimeError, match="broke"):
            bad.check()
        bad.stop(1.0)
        assert not bad._thread.is_alive() and (bad._encoder is None or not bad._encoder.is_alive())


def test_analysis_worker_overlap_gives_the_sequential_numbers() -> None:
    """The real engine: encoder one frame ahead on its own thread == everything in one thread."""
    from dino_explorer.companion.analysis_worker import AnalysisWorker
    from dino_explorer.companion.config import config_from_dict
    from dino_explorer.companion.engine import Engine

    rng = np.random.default_rng(5)
    scene = rng.integers(0, 255, (90, 300, 3), dtype=np.uint8)
    frames = [np.ascontiguousarray(scene[:, 5 * k : 5 * k + 160]) for k in range(25)]
    out = {}
    for overlap in (False, True):
        cfg = config_from_dict({"predictor": {"hidden": 16}, "extractor": {"warmup": 5}}, env={})
        eng = Engine.from_config(cfg)
        w = AnalysisWorker(eng, lambda t: None, block=True, overlap=overlap)
        w.start()
        for k, f in enumerate(frames):
            w.submit(k / 10.0, f)
        w.drain(30.0)
        res = w.results()
        w.stop(5.0)
        w.check()
        out[overlap] = [(r.t_s, r.z.tobytes(), tuple(r.m), r.s_comp) for r in res]
    assert len(out[True]) == len(frames)
    assert [x[:3] for x in out[True]] == [x[:3] for x in out[False]]
    # the region score reads the patch grid, whose float32 values OpenCV computes a last bit apart
    # on another thread (measured: 1.2e-7 at most); a frame out of order would differ by O(1)
    assert [x[3] for x in out[True]] == pytest.approx([x[3] for x in out[False]], rel=1e-6)
    assert len({round(x[3], 3) for x in out[True]}) > 10  # the scores do vary frame to frame


# ----------------------------------------------------------------------------- link over serial
def test_link_over_a_pty_serial_port_finds_the_vehicle() -> None:
    import pty
    import time

    from dino_explorer.companion.config import MavlinkConfig
    from dino_explorer.companion.mavlink.link import MavLink

    master, slave = pty.openpty()
    link = MavLink(MavlinkConfig(connection=os.ttyname(slave), baud=57600, heartbeat_hz=10.0))
    link.start()
    try:
        vehicle = mav.MAVLink(None, srcSystem=3, srcComponent=1)
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
        end = time.monotonic() + 5
        while not link.link_up and time.monotonic() < end:
            os.write(master, hb.pack(vehicle))
            pace(0.1)  # the vehicle's heartbeat, at 10 Hz until the link hears one
        assert link.link_up and link.vehicle_sysid == 3 and link.system_id == 3
        # our heartbeat comes out of the serial port, as system 3 component 192
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        ours = []
        end = time.monotonic() + 3
        while not ours and time.monotonic() < end:
            for m in parser.parse_buffer(os.read(master, 4096)) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 3 and m.get_srcComponent() == 192:
                    ours.append(m)
        assert ours and ours[0].type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    finally:
        link.stop()
        os.close(master)
        os.close(slave)


def test_link_with_absent_serial_device_keeps_running() -> None:
    from dino_explorer.companion.config import MavlinkConfig
    from dino_explorer.companion.mavlink.link import MavLink

    link = MavLink(MavlinkConfig(connection="/dev/ttyDOES_NOT_EXIST", link_timeout_s=0.5))
    link.start()  # warns and retries in the background; never raises
    try:
        assert not link.wait_vehicle(0.3) and link.state == "closed"
        assert link.send(messages.heartbeat()) is False
    finally:
        link.stop()


def test_bad_connection_strings() -> None:
    from dino_explorer.companion.mavlink.link import check_connection

    for ok in ("/dev/ttyACM0", "udpin:0.0.0.0:14555", "udpout:192.168.2.1:14550", "tcp:127.0.0.1:5760"):
        assert check_connection(ok) == ok
    for bad, word in (("udp:1.2.3.4:5", "SCHEME"), ("udpin:host:port", "'port'"), ("tcp:h:0", "out of range")):
        with pytest.raises(UserError, match=word):
            check_connection(bad)
