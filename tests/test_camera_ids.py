"""The camera component's id beside BlueOS's camera manager (MCM).

MCM gives each stream's camera the lowest free id of 100-105 (mavlink-camera-manager,
src/lib/mavlink/manager.rs ``new_component_id``; BlueOS: ``--mavlink-camera-component-id-range=100-105``
in core/start-blueos-core) and sends its HEARTBEAT (type MAV_TYPE_CAMERA) at 1 Hz as the
vehicle's system id. The daemon listens, then takes the top free id; a later collision moves it.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.mavlink.camera import CAMERA_ID_TIMEOUT_S, CameraIdChooser, Storage
from dino_explorer.companion.mavlink.vehicle import VehicleLink, VehicleState
from tests.daemon_support import wait_until

SYSID = 1


# ------------------------------------------------------------------ the choice, by hand
def test_no_id_before_the_probe_ends_then_the_preferred_one():
    ch = CameraIdChooser(105, probe_s=3.0)
    assert ch.current(0.0) is None  # the link has not started: no probe yet
    ch.begin(10.0)
    assert ch.current(12.9) is None
    assert ch.current(13.0) == 105


def test_mcm_cameras_at_the_bottom_leave_the_top():
    ch = CameraIdChooser(105, probe_s=2.0)
    ch.begin(0.0)
    for cid in (100, 101, 102):
        ch.heard(cid, 0.5)
    ch.heard(192, 0.5)  # not a camera id: ignored
    assert ch.current(2.0) == 105


def test_preferred_in_use_takes_the_highest_free():
    ch = CameraIdChooser(105, probe_s=1.0)
    ch.begin(0.0)
    ch.heard(105, 0.2)
    ch.heard(104, 0.3)
    assert ch.current(1.0) == 103
    other = CameraIdChooser(101, probe_s=1.0)  # a configured id is kept where it is free
    other.begin(0.0)
    other.heard(100, 0.1)
    assert other.current(1.0) == 101


def test_a_collision_later_moves_and_is_logged(caplog):
    ch = CameraIdChooser(105, probe_s=0.0)
    ch.begin(0.0)
    assert ch.current(0.0) == 105
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.mavlink.camera"):
        ch.heard(105, 5.0)
    assert ch.current(5.0) == 104 and ch.moves == 1
    assert "another camera of this system uses it" in caplog.text


def test_all_taken_means_none_until_one_goes_silent(caplog):
    ch = CameraIdChooser(105, probe_s=1.0)
    ch.begin(0.0)
    for cid in range(100, 106):
        ch.heard(cid, 0.5)
    with caplog.at_level(logging.ERROR, logger="dino_explorer.companion.mavlink.camera"):
        assert ch.current(1.0) is None
        assert ch.current(2.0) is None
    assert caplog.text.count("are all taken") == 1  # logged once, not every tick
    for cid in (100, 101, 102, 104, 105):
        ch.heard(cid, 0.5 + CAMERA_ID_TIMEOUT_S)  # 103 falls silent
    assert ch.current(0.5 + CAMERA_ID_TIMEOUT_S) == 103


def test_out_of_range_preferred_id_is_refused():
    with pytest.raises(ValueError, match="not in 100-105"):
        CameraIdChooser(99, 1.0)


# ------------------------------------------------------------------ against a peer that plays MCM
class McmPeer:
    """An autopilot (1/1, so the link locks onto system 1) and MCM's cameras (1/100.., type
    CAMERA) sending HEARTBEATs at 1 Hz to the daemon's udpin port; records what comes back."""

    def __init__(self, port: int, cameras: list[int]) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=SYSID, dialect="common")
        self.cameras = list(cameras)
        self.heard: list[tuple[float, int, int]] = []  # (t, compid, type) of HEARTBEATs received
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
                self.conn.mav.srcComponent = 1
                self.conn.mav.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
                for cid in list(self.cameras):
                    self.conn.mav.srcComponent = cid
                    self.conn.mav.heartbeat_send(mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            if m is not None:
                with self.lock:
                    self.heard.append((time.monotonic(), m.get_srcComponent(), m.type))

    def camera_heartbeats(self, since: float) -> list[int]:
        """The component ids of the camera HEARTBEATs received since ``since``, in order."""
        with self.lock:
            return [c for t, c, ty in self.heard if t >= since and ty == mav.MAV_TYPE_CAMERA]

    def cameras_heard(self, since: float) -> set[int]:
        return set(self.camera_heartbeats(since))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.conn.close()


@pytest.mark.integration
def test_daemon_link_beside_mcm_cameras_takes_the_top_and_moves_on_collision(tmp_path: Path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:  # an ephemeral port for the udpin
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cfg = config_from_dict(
        {"mavlink": {"connection": f"udpin:127.0.0.1:{port}", "wait_vehicle_s": 5.0, "camera_id_probe_s": 1.5}},
        "<test>",
        env={},
    ).mavlink
    assert cfg.camera_component_id == 105  # the default: the top id
    events = EventLog(tmp_path / "events.jsonl")
    link = VehicleLink(
        cfg, time.monotonic, events, VehicleState(cfg.rate_scale_rad_s), lambda: None, lambda: Storage(1.0, 0.0, 1.0)
    )
    peer = McmPeer(port, cameras=[100, 101, 105])  # MCM's two streams, and something else on 105
    stop = threading.Event()

    def loop() -> None:  # the daemon's loop calls tick() every iteration
        while not stop.wait(0.05):
            link.tick(time.monotonic())

    ticker = threading.Thread(target=loop, daemon=True)
    try:
        link.start(stop)
        ticker.start()
        t0 = time.monotonic()
        assert wait_until(lambda: peer.cameras_heard(t0), 10.0), "no camera heartbeat from the daemon"
        assert peer.cameras_heard(t0) == {104}  # 105 was taken: the highest free id
        # a camera appears on the daemon's id 104: the daemon moves to the highest free one, 103
        peer.cameras = [100, 101, 102, 104, 105]
        t1 = time.monotonic()
        assert wait_until(lambda: 103 in peer.cameras_heard(t1 + 1.5), 10.0)
        t2 = time.monotonic() + 1.5
        # two camera heartbeats (1 Hz) after the move has settled: only the new id is heard
        wait_until(lambda: len(peer.camera_heartbeats(t2)) >= 2, 10.0, "two camera heartbeats after the move")
        assert peer.cameras_heard(t2) == {103}
        assert link.camera_ids is not None and link.camera_ids.moves == 1
    finally:
        stop.set()
        peer.close()
        link.stop(2.0)
        events.close()
