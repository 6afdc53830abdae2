"""The daemon's camera component as QGroundControl meets it: through a router, with the stream.

A pymavlink peer plays QGroundControl (system 255, component 190, its own HEARTBEAT at 1 Hz, as
the autopilot forwards nothing to a silent link) and asks exactly what QGroundControl asks, in
its order and with its delays (src/Camera/CameraDiscoveryStateMachine.cc and
VehicleCameraControl.cc, see dino_explorer/companion/mavlink/camera.py): on the first HEARTBEAT of a component
100-105 of the vehicle, CAMERA_INFORMATION; then +0.5 s CAMERA_SETTINGS, +1 s
VIDEO_STREAM_INFORMATION (stream 0), +1.5 s CAMERA_CAPTURE_STATUS, +2 s STORAGE_INFORMATION, then
VIDEO_STREAM_STATUS of the stream it shows; each with MAV_CMD_REQUEST_MESSAGE, and once more with
the legacy command QGroundControl uses on every other retry. Then it listens where
QGroundControl's VideoManager would (``udp://0.0.0.0:<uri>`` for an RTPUDP stream), depacketizes
the RTP/H.264 (RFC 6184) and decodes it with FFmpeg, and checks the trigger captures against the
event log. Routers: the project's simulated vehicle (always) and the real ArduSub SITL from
../shared/ardusub (skipped, with the reason, when the binary is absent).
"""

from __future__ import annotations

import itertools
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from tests.daemon_support import (
    ListSource,
    daemon_config,
    make_video,
    video_frames,
    wait_analysis,
    wait_until,
)
from tests.ports import free_rtp_port, free_udp_ports
from tests.waiting import pace

GCS = (255, 190)
CAMERA_IDS = range(mav.MAV_COMP_ID_CAMERA, mav.MAV_COMP_ID_CAMERA6 + 1)
W, H, FPS = 96, 64, 10


class QgcPeer:
    """Receives everything in a thread; sends as QGroundControl does."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=GCS[0], source_component=GCS[1], dialect="common", autoreconnect=True
        )
        self.msgs: list[tuple[float, Any]] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except OSError:
                pace(0.05)  # the socket is reconnecting (autoreconnect): try again shortly
                continue
            if m is not None and m.get_type() != "BAD_DATA":
                with self.lock:
                    self.msgs.append((time.monotonic(), m))

    def of(self, mtype: str, comp: int | None = None, since: float = 0.0) -> list[Any]:
        with self.lock:
            return [
                m
                for t, m in self.msgs
                if t >= since and m.get_type() == mtype and (comp is None or m.get_srcComponent() == comp)
            ]

    def wait(self, pred, timeout_s: float) -> Any:
        return wait_until(pred, timeout_s)

    def ask(
        self,
        sysid: int,
        comp: int,
        cmd: int,
        p1: float = 0,
        p2: float = 0,
        want: str | None = None,
        timeout_s: float = 5.0,
    ) -> tuple[Any, Any]:
        """Send one command to ``comp``; (its COMMAND_ACK, the ``want`` message after it)."""
        t0 = time.monotonic()
        self.conn.mav.command_long_send(sysid, comp, cmd, 0, float(p1), float(p2), 0, 0, 0, 0, 0)
        ack = self.wait(lambda: [a for a in self.of("COMMAND_ACK", comp, t0) if a.command == cmd], timeout_s)
        msg = self.wait(lambda: self.of(want, comp, t0), timeout_s) if want else []
        return (ack[0] if ack else None), (msg[0] if msg else None)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.conn.close()


class RtpH264:
    """Listen like QGroundControl's udpsrc on 0.0.0.0:port; depacketize (RFC 6184) and decode."""

    START = b"\0\0\0\1"

    def __init__(self, port: int) -> None:
        import av

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0", port))
        self.sock.settimeout(0.2)
        self.codec = av.CodecContext.create("h264", "r")
        self.frames: list[tuple[int, int]] = []
        self.payload_types: set[int] = set()
        self.undecodable = 0

    def annexb(self, pkt: bytes) -> bytes:
        """One RTP packet's H.264 as Annex B bytes (single NAL unit, STAP-A or FU-A)."""
        b0 = pkt[0]
        assert b0 >> 6 == 2, "not RTP version 2"
        off = 12 + 4 * (b0 & 0x0F)
        if b0 & 0x10:  # header extension
            off += 4 + 4 * struct.unpack("!H", pkt[off + 2 : off + 4])[0]
        self.payload_types.add(pkt[1] & 0x7F)
        p = pkt[off:]
        kind = p[0] & 0x1F
        if 1 <= kind <= 23:
            return self.START + p
        if kind == 24:  # STAP-A: [size][NAL]...
            out, i = bytearray(), 1
            while i + 2 <= len(p):
                n = struct.unpack("!H", p[i : i + 2])[0]
                out += self.START + p[i + 2 : i + 2 + n]
                i += 2 + n
            return bytes(out)
        if kind == 28:  # FU-A: the start fragment carries the rebuilt NAL header
            if p[1] & 0x80:
                return self.START + bytes([(p[0] & 0xE0) | (p[1] & 0x1F)]) + p[2:]
            return p[2:]
        return b""

    def receive(self, want_frames: int, timeout_s: float) -> None:
        import av

        end = time.monotonic() + timeout_s
        while time.monotonic() < end and len(self.frames) < want_frames:
            try:
                pkt = self.sock.recv(65536)
            except TimeoutError:
                continue
            for packet in self.codec.parse(self.annexb(pkt)):
                try:
                    decoded = self.codec.decode(packet)
                except av.InvalidDataError:  # joined mid-stream: frames before the next SPS/PPS + IDR
                    self.undecodable += 1
                    continue
                self.frames.extend((f.width, f.height) for f in decoded)

    def close(self) -> None:
        self.sock.close()


def discover(peer: QgcPeer, sysid: int, timeout_s: float = 20.0) -> int:
    """QGCCameraManager::_handleHeartbeat: a camera component of the vehicle's system."""
    hbs = peer.wait(
        lambda: [
            m
            for m in peer.of("HEARTBEAT")
            if m.get_srcSystem() == sysid and m.get_srcComponent() in CAMERA_IDS and m.type == mav.MAV_TYPE_CAMERA
        ],
        timeout_s,
    )
    assert hbs, "no camera HEARTBEAT reached the ground station"
    assert hbs[0].autopilot == mav.MAV_AUTOPILOT_INVALID
    return hbs[0].get_srcComponent()


def qgc_session(peer: QgcPeer, sysid: int, cam: int) -> dict[str, Any]:
    """QGroundControl's requests, in its order and with its delays; every ACK must be ACCEPTED."""
    got: dict[str, Any] = {}
    steps = [  # (delay after CAMERA_INFORMATION, command, p1, p2, message)
        (0.0, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION, 0, "CAMERA_INFORMATION"),
        (0.5, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_SETTINGS, 0, "CAMERA_SETTINGS"),
        (1.0, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, 0, "VIDEO_STREAM_INFORMATION"),
        (1.5, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, 0, "CAMERA_CAPTURE_STATUS"),
        (2.0, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_STORAGE_INFORMATION, 0, "STORAGE_INFORMATION"),
        (2.0, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS, 1, "VIDEO_STREAM_STATUS"),
        # the legacy forms of the retries
        (2.0, mav.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1, 0, "CAMERA_INFORMATION"),
        (2.0, mav.MAV_CMD_REQUEST_CAMERA_SETTINGS, 1, 0, "CAMERA_SETTINGS"),
        (2.0, mav.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION, 0, 0, "VIDEO_STREAM_INFORMATION"),
        (2.0, mav.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS, 1, 0, "CAMERA_CAPTURE_STATUS"),
        (2.0, mav.MAV_CMD_REQUEST_STORAGE_INFORMATION, 0, 1, "STORAGE_INFORMATION"),
        (2.0, mav.MAV_CMD_REQUEST_VIDEO_STREAM_STATUS, 1, 0, "VIDEO_STREAM_STATUS"),
    ]
    t_info = time.monotonic()
    for delay, cmd, p1, p2, name in steps:
        pace(max(0.0, t_info + delay - time.monotonic()))  # QGroundControl's own schedule
        ack, msg = peer.ask(sysid, cam, cmd, p1, p2, name)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, (cmd, p1, ack)
        assert (ack.target_system, ack.target_component) == GCS
        assert msg is not None, f"{name} not received after command {cmd}"
        got.setdefault(name, msg)
        if name == "CAMERA_INFORMATION" and delay == 0.0:
            t_info = time.monotonic()
    return got


def check_session(got: dict[str, Any]) -> int:
    info, vs = got["CAMERA_INFORMATION"], got["VIDEO_STREAM_INFORMATION"]
    assert info.flags & mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM  # else QGC never asks for streams
    assert info.cam_definition_uri == ""  # "basic": QGC asks for no camera parameters
    assert vs.type == mav.VIDEO_STREAM_TYPE_RTPUDP and vs.encoding == mav.VIDEO_STREAM_ENCODING_H264
    assert vs.uri.isdigit(), vs.uri  # VideoManager: udp://0.0.0.0:<uri> in every QGC version
    assert (vs.resolution_h, vs.resolution_v) == (W, H) and vs.framerate == FPS
    assert got["VIDEO_STREAM_STATUS"].stream_id == vs.stream_id == 1
    assert got["STORAGE_INFORMATION"].status == mav.STORAGE_STATUS_READY
    return int(vs.uri)


def run_case(tmp_path: Path, peer_url: str, daemon_conn: str, sysid: int, ready=lambda: None) -> None:
    from dino_explorer.companion.daemon import Daemon
    from dino_explorer.companion.eventlog import EventLog

    up_port = free_rtp_port()
    video = make_video(tmp_path / "dive.mp4", seconds=10.0, fps=FPS, size=(W, H), change_every_s=2.5)
    cfg = daemon_config(
        tmp_path,
        video,
        mavlink={"enabled": True, "connection": daemon_conn, "wait_vehicle_s": 20.0},
        uplink={"enabled": True, "host": "127.0.0.1", "port": up_port, "window_s": 1.0},
        analysis={"rate_hz": 5.0, "when_behind": "wait"},
    )
    peer = QgcPeer(peer_url)
    ready()  # the router takes the daemon now
    daemon = Daemon(cfg, ListSource(video_frames(video), fps=FPS, realtime=True))
    daemon.services.camera.clock = daemon.clock
    stop = threading.Event()
    th = threading.Thread(target=daemon.run, args=(stop,), daemon=True)
    th.start()
    rtp = None
    try:
        assert peer.wait(lambda: daemon.services.vehicle.link.link_up, 30.0), "vehicle never seen"
        daemon.services.camera.release.set()
        cam = discover(peer, sysid)
        assert cam == 105  # the default: the top camera id (no other camera on this system)
        got = qgc_session(peer, sysid, cam)
        port = check_session(got)
        assert port == up_port
        rtp = RtpH264(port)  # where QGroundControl would listen
        rtp.receive(want_frames=3, timeout_s=15.0)
        assert len(rtp.frames) >= 3 and set(rtp.frames) == {(W, H)}, rtp.frames
        assert rtp.payload_types == {96}
        src = daemon.services.camera
        assert peer.wait(lambda: src.delivered >= len(src._frames), 30.0)
        wait_analysis(daemon)
        events = EventLog(tmp_path / "state" / "events.jsonl")
        recs = list(events.iter_records())
        events.close()
        assert recs, "expected triggers from the scene changes, got none"
        # the last trigger's announcement is on the wire
        peer.wait(lambda: len(peer.of("CAMERA_IMAGE_CAPTURED")) >= len(recs), 10.0)
        caps = peer.of("CAMERA_IMAGE_CAPTURED")
        # once per trigger, from the camera component, in order, as logged
        assert [(c.get_srcComponent(), c.image_index) for c in caps] == [(cam, r.seq) for r in recs]
        assert [c.time_boot_ms for c in caps] == [r.time_boot_ms for r in recs]
        ack, st = peer.ask(
            sysid,
            cam,
            mav.MAV_CMD_REQUEST_MESSAGE,
            mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS,
            want="CAMERA_CAPTURE_STATUS",
        )
        assert ack.result == mav.MAV_RESULT_ACCEPTED and st.image_count == len(recs)
        ack, again = peer.ask(
            sysid,
            cam,
            mav.MAV_CMD_REQUEST_MESSAGE,
            mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED,
            len(recs) - 1,
            want="CAMERA_IMAGE_CAPTURED",
        )
        assert ack.result == mav.MAV_RESULT_ACCEPTED and again is not None
        # QGroundControl drops a camera it has not heard for 5 s
        t_hb = [t for t, m in peer.msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == cam]
        assert max(b - a for a, b in itertools.pairwise(t_hb)) < 3.0
    finally:
        stop.set()
        th.join(20.0)
        peer.close()
        if rtp is not None:
            rtp.close()
    assert not th.is_alive()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_qgc_camera_protocol_through_the_sim_router(tmp_path: Path) -> None:
    from dino_explorer.sim.vehicle import Vehicle, VehicleConfig
    from dino_explorer.sim.world import World, load_scenario

    gcs_port, comp_port = free_udp_ports(2)
    cam_video = make_video(tmp_path / "vehicle_cam.mp4", seconds=2.0, fps=FPS, size=(W, H))  # never started
    world = World(seed=2, minutes=0.2, scenario=load_scenario(None), width=W, height=H, fps=float(FPS))
    vehicle = Vehicle(
        VehicleConfig(
            gcs_url=f"udpout:127.0.0.1:{gcs_port}",
            companion_url=f"udpout:127.0.0.1:{comp_port}",
            video=cam_video,
            width=W,
            height=H,
            fps=float(FPS),
            video_port=free_rtp_port(),
            sdp_path=None,
            auto_camera=False,
            linger_s=0.2,
        ),
        world,
    )
    vehicle.start()
    stop = threading.Event()
    th = threading.Thread(target=vehicle.run, args=(stop,), daemon=True)
    th.start()
    try:
        run_case(tmp_path, f"udpin:127.0.0.1:{gcs_port}", f"udpin:127.0.0.1:{comp_port}", 1)
    finally:
        stop.set()
        th.join(10.0)
        vehicle.close()


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_qgc_camera_protocol_through_ardusub(tmp_path: Path) -> None:
    from dino_explorer.sim.ardusub import ArduSub, find_binary

    binary, why = find_binary()
    if binary is None:
        pytest.skip(why)
    with ArduSub(binary, tmp_path / "sitl") as sitl:
        # the ground station first: SERIAL0 waits for its first client before the main loop runs
        run_case(
            tmp_path,
            f"tcp:127.0.0.1:{sitl.gcs_port}",
            f"tcp:127.0.0.1:{sitl.companion_port}",
            1,
            ready=lambda: sitl.wait_listening(sitl.companion_port),
        )
