"""The daemon against a minimal pymavlink peer over loopback UDP (autopilot + GCS in one)."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.daemon import Daemon
from dino_explorer.companion.eventlog import EventLog
from tests.daemon_support import (
    ListSource,
    daemon_config,
    make_video,
    video_frames,
    wait_analysis,
    wait_until,
)
from tests.ports import free_udp_port

VEHICLE_SYSID = 7
ROLL, PITCH, YAW = 0.1, -0.2, 0.3


class Peer:
    """Plays the autopilot (HEARTBEAT type SUBMARINE, ATTITUDE, GLOBAL_POSITION_INT) and records
    everything the daemon sends; sends GCS commands as system 255."""

    def __init__(self, port: int, drop_index: int | None = None) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=VEHICLE_SYSID, source_component=1, dialect="common"
        )
        self.drop_index = drop_index
        self.msgs: list = []
        self.lock = threading.Lock()
        self.tx = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _send(self, msg, sysid: int = VEHICLE_SYSID, compid: int = 1) -> None:
        with self.tx:
            self.conn.mav.srcSystem, self.conn.mav.srcComponent = sysid, compid
            self.conn.mav.send(msg)

    def _run(self) -> None:
        next_hb = next_att = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.5
                self._send(
                    mav.MAVLink_heartbeat_message(
                        mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mav.MAV_STATE_ACTIVE, 3
                    )
                )
            if now >= next_att:
                next_att = now + 0.05
                self._send(mav.MAVLink_attitude_message(int(now * 1000) & 0xFFFFFFFF, ROLL, PITCH, YAW, 0.2, 0.0, -0.1))
                self._send(mav.MAVLink_global_position_int_message(0, 473977420, 85455940, -5000, -5000, 0, 0, 0, 0))
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if (
                m.get_type() == "CAMERA_IMAGE_CAPTURED"
                and m.image_index == self.drop_index
                and not any(
                    x.get_type() == "CAMERA_IMAGE_CAPTURED" and x.image_index == self.drop_index for x in self.msgs
                )
            ):
                self.drop_index = None  # drop the first copy only
                with self.lock:
                    self.msgs.append(("dropped", m))
                continue
            with self.lock:
                self.msgs.append(m)

    def of(self, mtype: str) -> list:
        with self.lock:
            return [m for m in self.msgs if not isinstance(m, tuple) and m.get_type() == mtype]

    def wait(self, pred, timeout: float = 10.0):
        return wait_until(pred, timeout)

    def request(self, msg_id: int, param2: float = 0.0, compid: int = 192) -> None:
        self._send(
            mav.MAVLink_command_long_message(
                VEHICLE_SYSID, compid, mav.MAV_CMD_REQUEST_MESSAGE, 0, float(msg_id), param2, 0, 0, 0, 0, 0
            ),
            sysid=255,
            compid=190,
        )


def quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return [w, x, y, z]


@pytest.mark.integration
def test_daemon_over_loopback_udp(tmp_path: Path) -> None:
    port = free_udp_port()
    video = make_video(tmp_path / "dive.mp4", seconds=8.0, fps=10, change_every_s=2.0)
    cfg = daemon_config(
        tmp_path,
        video,
        mavlink={"enabled": True, "connection": f"udpin:127.0.0.1:{port}", "wait_vehicle_s": 5.0, "heartbeat_hz": 4.0},
        camera={"stall_timeout_s": 0.5},
        # the paper's extractor with daemon_config's short refractory: this test needs
        # several triggers in 8 s (the excess default waits 5 s between triggers)
        surprise={"detector": "paper"},
    )
    frames = video_frames(video)
    peer = Peer(port, drop_index=1)
    peer.thread.start()
    daemon = Daemon(cfg, ListSource(frames, fps=10, realtime=True))
    daemon.services.camera.clock = daemon.clock
    stop = threading.Event()
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(rc=daemon.run(stop)), daemon=True)
    th.start()
    try:
        assert peer.wait(lambda: daemon.services.vehicle.link.link_up), "vehicle never seen"
        src = daemon.services.camera
        src.notices.append(("drop", "test camera unplugged"))
        src.release.set()
        assert peer.wait(lambda: src.delivered >= len(frames), 30.0)
        wait_analysis(daemon)
        with EventLog(tmp_path / "state" / "events.jsonl") as log:
            n = log.count
        assert n >= 2, f"expected at least two triggers from the scene changes, got {n}"
        # the last trigger's announcement is on the wire (CAMERA_IMAGE_CAPTURED #1 is dropped)
        peer.wait(
            lambda: (
                any(m.text.startswith(f"DINO trigger #{n - 1} ") for m in peer.of("STATUSTEXT"))
                and len(peer.of("CAMERA_IMAGE_CAPTURED")) >= n - 1
            )
        )

        hbs = [m for m in peer.of("HEARTBEAT") if m.get_srcComponent() == 192]
        assert hbs and hbs[-1].type == mav.MAV_TYPE_ONBOARD_CONTROLLER
        assert hbs[-1].autopilot == mav.MAV_AUTOPILOT_INVALID
        assert hbs[-1].get_srcSystem() == VEHICLE_SYSID

        intervals = {int(m.param1) for m in peer.of("COMMAND_LONG") if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
        assert {
            mav.MAVLINK_MSG_ID_ATTITUDE,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        } <= intervals
        names = {m.name for m in peer.of("NAMED_VALUE_FLOAT")}
        assert {"SURPRISE", "SURP_THR", "BSR"} <= names, names
        warnings = [m.text for m in peer.of("STATUSTEXT") if m.severity == mav.MAV_SEVERITY_WARNING]
        assert "DINO camera: test camera unplugged" in warnings
        assert peer.wait(
            lambda: (
                "DINO camera stalled"
                in [m.text for m in peer.of("STATUSTEXT") if m.severity == mav.MAV_SEVERITY_WARNING]
            )
        )

        texts = [m.text for m in peer.of("STATUSTEXT") if m.text.startswith("DINO trigger #")]
        assert [int(t.split("#")[1].split()[0]) for t in texts] == list(range(n))
        assert all(
            m.severity == mav.MAV_SEVERITY_NOTICE for m in peer.of("STATUSTEXT") if m.text.startswith("DINO trigger")
        )
        caps = peer.of("CAMERA_IMAGE_CAPTURED")
        assert [c.image_index for c in caps] == [i for i in range(n) if i != 1]  # #1 was dropped
        c0 = caps[0]
        assert c0.capture_result == 1 and c0.lat == 473977420 and c0.lon == 85455940
        assert c0.relative_alt == -5000
        assert c0.q == pytest.approx(quaternion(ROLL, PITCH, YAW), abs=1e-5)
        assert c0.file_url.startswith("http://127.0.0.1:") and c0.file_url.endswith("event_000000.mp4")
        with EventLog(tmp_path / "state" / "events.jsonl") as log:
            log0, log1 = log.get(0), log.get(1)
        assert c0.time_boot_ms == log0.time_boot_ms and c0.time_utc == log0.time_utc_us

        # the GCS recovers the dropped one
        peer.request(mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 1)
        acks = peer.wait(lambda: [a for a in peer.of("COMMAND_ACK") if a.command == mav.MAV_CMD_REQUEST_MESSAGE])
        assert acks and acks[0].result == mav.MAV_RESULT_ACCEPTED and acks[0].target_system == 255
        rec = peer.wait(lambda: [c for c in peer.of("CAMERA_IMAGE_CAPTURED") if c.image_index == 1])
        assert rec, "CAMERA_IMAGE_CAPTURED #1 not re-sent"
        assert rec[0].time_boot_ms == log1.time_boot_ms

        # an index that does not exist is denied
        peer.request(mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, n + 50)
        assert peer.wait(lambda: [a for a in peer.of("COMMAND_ACK") if a.result == mav.MAV_RESULT_DENIED])

        peer.request(mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS)
        st = peer.wait(lambda: peer.of("CAMERA_CAPTURE_STATUS"))
        assert st and st[0].image_count == n
    finally:
        stop.set()
        th.join(15.0)
        peer.stop.set()
        peer.thread.join(2.0)
        peer.conn.close()
    assert not th.is_alive() and result.get("rc") == 0
    assert math.isfinite(daemon.services.video.ledger().bsr)
