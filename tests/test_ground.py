"""Ground station: gap detection and bounded recovery against a tiny fake companion (loopback),
clip download with retry, the frame-union count, and the pure index tracker."""

from __future__ import annotations

import functools
import http.server
import threading
import time
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.ground.gaps import IndexTracker
from dino_explorer.ground.station import GroundConfig, GroundStation, analysis_span
from dino_explorer.sim.mav import connect, drain, mavlink
from dino_explorer.sim.video_counter import CLOCK_HZ, count_frames, decode_pts
from tests.ports import free_udp_port
from tests.waiting import pace, wait_until


def write_clip(path: Path, n: int) -> None:
    with av.open(str(path), "w", format="mp4") as c:
        st = c.add_stream("libx264", rate=30)
        st.width, st.height, st.pix_fmt = 64, 48, "yuv420p"
        for i in range(n):
            f = av.VideoFrame.from_ndarray(np.full((48, 64, 3), 8 * i, np.uint8), format="rgb24")
            for p in st.encode(f):
                c.mux(p)
        for p in st.encode(None):
            c.mux(p)


class FakeCompanion:
    """Announces triggers 0..4 but 'loses' #2 and #4 on the first send; ignores the first request
    for #2; answers later requests (and CAMERA_CAPTURE_STATUS) like the daemon does."""

    def __init__(self, port: int, base_url: str) -> None:
        self.conn = connect(f"udpout:127.0.0.1:{port}", 1, 192)
        self.base_url = base_url
        self.requests: list[int] = []
        self.ignored_once: set[int] = set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def captured(self, i: int):
        url = f"{self.base_url}event_{i:06d}.mp4".encode()
        return self.conn.mav.camera_image_captured_encode(1000 * (i + 1), 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], i, 1, url)

    def run(self) -> None:
        m = self.conn.mav
        t_next = 0.0
        sent = False
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= t_next:
                t_next = now + 0.5
                m.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
                m.named_value_float_send(int(now * 1000) & 0xFFFFFFFF, b"SURPRISE", 0.25)
                if not sent:
                    for i in (0, 1, 3):
                        m.send(self.captured(i))
                    sent = True
            for msg in drain(self.conn):
                if msg.get_type() != "COMMAND_LONG" or msg.command != mavlink.MAV_CMD_REQUEST_MESSAGE:
                    continue
                assert (msg.target_system, msg.target_component) == (1, 192)
                ack = lambda r, msg=msg: m.command_ack_send(  # noqa: E731
                    msg.command, r, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
                if int(msg.param1) == mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS:
                    ack(mavlink.MAV_RESULT_ACCEPTED)
                    m.camera_capture_status_send(0, 0, 0, 0.0, 0, float("nan"), 5)
                elif int(msg.param1) == mavlink.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED:
                    i = int(msg.param2)
                    self.requests.append(i)
                    if i == 2 and i not in self.ignored_once:
                        self.ignored_once.add(i)
                        continue
                    ack(mavlink.MAV_RESULT_ACCEPTED)
                    m.send(self.captured(i))
            pace(0.005)  # drain() does not block: poll the socket, as the daemon's loop does


@pytest.fixture()
def clip_server(tmp_path: Path):
    served = tmp_path / "served"
    served.mkdir()
    hits: list[tuple[str, int]] = []  # (path, status) of each request answered

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_request(self, code: int | str = "-", size: int | str = "-") -> None:
            hits.append((self.path, int(code)))

        def log_message(self, format: str, *args: object) -> None:
            pass

    handler = functools.partial(Handler, directory=str(served))
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield served, f"http://127.0.0.1:{srv.server_address[1]}/", hits
    srv.shutdown()
    t.join(5)
    srv.server_close()


@pytest.mark.integration  # ground station against a loopback clip server: 2.0 s
def test_ground_recovers_gaps_and_downloads_clips(tmp_path: Path, clip_server) -> None:
    served, url, hits = clip_server
    for i in range(5):
        if i != 1:
            write_clip(served / f"event_{i:06d}.mp4", 6 + i)
    port = free_udp_port()
    cfg = GroundConfig(
        mavlink_url=f"udpin:127.0.0.1:{port}",
        jsonl_path=tmp_path / "g.jsonl",
        clips_dir=tmp_path / "clips",
        retry_s=0.3,
        max_tries=5,
        view=False,
    )
    g = GroundStation(cfg)
    g.start()
    fake = FakeCompanion(port, url)
    stop = threading.Event()
    runner = threading.Thread(target=g.run, args=(stop,), daemon=True)
    try:
        fake.thread.start()
        runner.start()
        # clip #1 appears late: 404 first, then 200
        wait_until(lambda: ("/event_000001.mp4", 404) in hits, 20.0, "a 404 for clip #1")
        write_clip(served / "event_000001.mp4", 7)
        wait_until(lambda: g.tracker.horizon == 5 and g.tracker.complete, 20.0, "all five triggers, none missing")
        stop.set()
        runner.join(5)
        assert g.settle(15)
        res = g.result()
    finally:
        fake.stop.set()
        fake.thread.join(5)
        g.close()
        fake.conn.close()
    assert [t.index for t in res.triggers] == [0, 1, 2, 3, 4]
    assert res.missing == () and res.lost == ()
    assert set(res.recovered) == {2, 4}
    assert fake.requests.count(2) >= 2  # the first request was ignored: retried
    assert 0 not in fake.requests and 1 not in fake.requests and 3 not in fake.requests
    assert [t.t_s for t in res.triggers] == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0])
    names = sorted(p.name for p in res.clips)
    assert names == [f"event_{i:06d}.mp4" for i in range(5)]
    for p in res.clips:
        assert p.read_bytes() == (served / p.name).read_bytes()
    assert len(decode_pts(tmp_path / "clips" / "event_000001.mp4")) == 7
    lines = (tmp_path / "g.jsonl").read_text().splitlines()
    assert any('"CAMERA_IMAGE_CAPTURED"' in ln for ln in lines)
    assert any('"request"' in ln for ln in lines)


def test_index_tracker_bounds_retries_and_outstanding() -> None:
    tr = IndexTracker(first_index=0, max_tries=3, retry_s=1.0, max_outstanding=2)
    assert tr.observe(0) and tr.observe(4) and not tr.observe(4)
    assert tr.missing() == [1, 2, 3]
    assert tr.due(0.0) == [1, 2]  # two outstanding at most
    assert tr.due(0.5) == []  # not before retry_s
    assert tr.due(1.0) == [1, 2]
    tr.observe(1)
    assert tr.due(2.0) == [2, 3]
    assert tr.due(3.0) == [3]  # 2 has had its 3 tries
    assert tr.due(4.0) == [3] and tr.lost == {2}
    assert tr.due(5.0) == [] and tr.lost == {2, 3}
    tr.observe_count(7)  # the companion says 7 exist: 5 and 6 are missing too
    assert tr.missing() == [2, 3, 5, 6] and tr.due(6.0) == [5, 6]
    assert tr.recovered == {1}


def test_frame_union_counts_each_frame_once() -> None:
    fps = 30.0
    tick = CLOCK_HZ / fps
    # companion clock starts at 10 s; base frames every second 10..29; full rate in [20, 23]
    base = [round((10 + k) * CLOCK_HZ) for k in range(20)]
    window = [round(20 * CLOCK_HZ + j * tick) for j in range(91)]
    live = sorted(set(base) | set(window))
    # the clip holds [17, 23] at full rate, time stamps from 0
    clip = [round(j * tick) for j in range(181)]
    fc = count_frames(live, [clip], fps)
    # union: base frames outside [17, 23] + every frame of [17, 23]
    outside = sum(1 for b in base if not 17 * CLOCK_HZ <= b <= 23 * CLOCK_HZ)
    assert fc.received == outside + 181
    assert fc.live == len(live) and fc.clip_only == 181 - 91 - 3
    assert fc.produced == 19 * 30 + 1  # 10 s .. 29 s
    assert fc.bsr == pytest.approx(1 - (outside + 181) / (19 * 30 + 1))
    # an untimed first frame counts as received; a reported span widens the production interval
    fc2 = count_frames(live, [clip], fps, span=(round(9.5 * CLOCK_HZ), round(29.5 * CLOCK_HZ)), untimed=1)
    assert fc2.received == fc.received + 1 and fc2.produced == 20 * 30 + 1


def test_frame_union_tells_jittered_frames_apart() -> None:
    # capture times jitter: two frames 20 ms apart are two frames, not one camera-rate slot
    fps = 30.0
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.015, 0.050, 200))  # 200 frames at ~30 FPS with heavy jitter
    live = [round(x * CLOCK_HZ) for x in t[100:]]  # the second half came live
    clip = [round((x - t[60]) * CLOCK_HZ) for x in t[60:140]]  # a clip of frames 60..139
    fc = count_frames(live, [clip], fps)
    assert fc.live == 100 and fc.clip_only == 40 and fc.received == 140
    assert fc.produced == round((t[199] - t[60]) * fps) + 1


def test_analysis_span_drops_a_flushed_last_sample() -> None:
    t = [0.0, 0.1, 0.2, 0.3]
    assert analysis_span(t) == (0.0, 0.3)
    assert analysis_span([*t, 2.32]) == (0.0, 0.3)  # released at the decoder's read timeout
    assert analysis_span([*t, 0.9]) == (0.0, 0.9)  # a 0.6 s stall is kept
    assert analysis_span([]) is None and analysis_span([5.0]) == (5.0, 5.0)
