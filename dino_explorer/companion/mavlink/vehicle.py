"""The daemon's side of the vehicle link: what it receives and what it sends, wired in one place.

:class:`VehicleState` keeps what the I/O thread receives (``ATTITUDE`` rates and attitude,
``GLOBAL_POSITION_INT``) behind a lock, for the analysis thread (the telemetry cue) and the
trigger announcer (the event's pose). :class:`VehicleLink` opens the :class:`MavLink` and
wires its callbacks: the telemetry into the state, ground-station commands to the command
handler and to the MAVLink camera component (their answers to the link as sink), the stream
rate requests each time the vehicle comes up. :class:`NoVehicle` stands in for it when
``[mavlink] enabled = false``: everything sent is dropped, the status says ``disabled``.
Both meet :class:`Vehicle`, what the daemon's loop and announcer need of the link.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from dino_explorer.companion.config import MavlinkConfig
from dino_explorer.companion.eventlog import EventLog, EventRecord
from dino_explorer.companion.mavlink import messages
from dino_explorer.companion.mavlink.camera import CameraComponent, CameraIdChooser, Storage, StreamInfo
from dino_explorer.companion.mavlink.commands import CommandHandler, stream_requests
from dino_explorer.companion.mavlink.link import MavLink
from dino_explorer.companion.mavlink.telemetry import AttitudeBuffer, Position

log = logging.getLogger(__name__)

Quaternion = tuple[float, float, float, float]


class VehicleState:
    """Telemetry received on the I/O thread, read by the analysis thread and the announcer."""

    def __init__(self, rate_scale_rad_s: float) -> None:
        self._buf = AttitudeBuffer(rate_scale_rad_s)
        self._lock = threading.Lock()

    def on_attitude(self, msg: Any, t: float) -> None:
        with self._lock:
            self._buf.push_attitude(t, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)

    def on_position(self, msg: Any, t: float) -> None:
        with self._lock:
            self._buf.push_position(t, msg.lat, msg.lon, msg.alt, msg.relative_alt)

    def cue(self, t_s: float) -> np.ndarray:
        """The scaled angular rates at ``t_s`` (zeros without recent ATTITUDE)."""
        with self._lock:
            return self._buf.cue(t_s).values

    def pose(self, t_s: float) -> tuple[Quaternion | None, Position | None]:
        """Attitude quaternion and position near ``t_s`` (None where too old or never received)."""
        with self._lock:
            return self._buf.quaternion(t_s), self._buf.position_at(t_s)


class Vehicle(Protocol):
    """What the daemon needs of the vehicle link (real or disabled)."""

    @property
    def state(self) -> str: ...
    def drop_summary(self) -> str | None: ...
    def send(self, msg: Any) -> None: ...
    def send_capture(self, rec: EventRecord) -> None: ...
    def check(self) -> None: ...
    def tick(self, now: float) -> None: ...
    def start(self, stop: threading.Event) -> None: ...
    def stop(self, timeout_s: float) -> None: ...


class VehicleLink:
    def __init__(
        self,
        cfg: MavlinkConfig,
        clock: Callable[[], float],
        events: EventLog,
        state: VehicleState,
        stream: Callable[[], StreamInfo | None],
        storage: Callable[[], Storage],
    ) -> None:
        self.cfg = cfg
        self.link = MavLink(cfg, clock)
        link = self.link
        self.clock = clock
        # the camera component's id: chosen beside the other cameras of the system (camera.py)
        self.camera_ids = (
            CameraIdChooser(cfg.camera_component_id, cfg.camera_id_probe_s) if cfg.camera_component_id else None
        )
        self._cam_id: int | None = None
        self._next_cam_hb = 0.0

        def time_boot_ms() -> int:
            return int(clock() * 1000)

        self.commands = CommandHandler(events, lambda: (link.system_id, link.component_id), time_boot_ms)
        link.on("COMMAND_LONG", lambda msg, t: self._send_all(self.commands.handle(msg)))
        # the MAVLink camera protocol as its own component (0: off)
        self.camera = (
            CameraComponent(events, lambda: (link.system_id, self._cam_id), time_boot_ms, stream, storage)
            if self.camera_ids is not None
            else None
        )
        if self.camera is not None:
            cam = self.camera
            link.on("COMMAND_LONG", lambda msg, t: self._send_all_as_camera(cam.handle(msg)))
            link.on("HEARTBEAT", self._on_heartbeat)
        link.on("ATTITUDE", state.on_attitude)
        link.on("GLOBAL_POSITION_INT", state.on_position)
        rates = {"ATTITUDE": cfg.attitude_hz, "GLOBAL_POSITION_INT": cfg.position_hz, "SERVO_OUTPUT_RAW": cfg.servo_hz}
        link.on_vehicle_up(
            lambda: self._send_all(stream_requests(link.vehicle_sysid or 1, link.vehicle_compid or 1, rates))
        )

    def _send_all(self, msgs: list[Any]) -> None:
        for msg in msgs:
            self.link.send(msg)

    def _on_heartbeat(self, msg: Any, t: float) -> None:
        if self.camera_ids is not None and msg.get_srcSystem() == self.link.system_id:
            self.camera_ids.heard(msg.get_srcComponent(), t)
            self._cam_id = self.camera_ids.current(t)

    def _send_all_as_camera(self, msgs: list[Any]) -> None:
        cam_id = self._cam_id
        for msg in msgs:
            if cam_id is None:  # no id yet (probing) or none free: the daemon's own component
                self.link.send(msg)
            else:
                self.link.send_as(msg, cam_id)

    @property
    def state(self) -> str:
        return self.link.state

    def drop_summary(self) -> str | None:
        return self.link.drop_summary()

    def send(self, msg: Any) -> None:
        self.link.send(msg)

    def send_capture(self, rec: EventRecord) -> None:
        """A new trigger's CAMERA_IMAGE_CAPTURED, once: from the camera component when there is one."""
        if self.camera is not None:
            self._send_all_as_camera(self.camera.captured(rec))
        else:
            self.send(messages.camera_image_captured(rec))

    def check(self) -> None:
        """Re-raise an error of the I/O thread."""
        self.link.check()

    def tick(self, now: float) -> None:
        """Periodic output of the loop: the camera component's heartbeat when due."""
        if self.camera is None or self.camera_ids is None:
            return
        self._cam_id = self.camera_ids.current(now)
        if self._cam_id is not None and now >= self._next_cam_hb:
            self._next_cam_hb = now + 1.0 / self.cfg.heartbeat_hz
            self.link.send_as(self.camera.heartbeat(), self._cam_id)

    def start(self, stop: threading.Event) -> None:
        """Open the link and wait up to ``wait_vehicle_s`` for the vehicle (or ``stop``)."""
        m = self.cfg
        self.link.start()
        if self.camera_ids is not None:
            self.camera_ids.begin(self.clock())
        if self.link.wait_vehicle(m.wait_vehicle_s, stop):
            log.info("vehicle link up (system %s)", self.link.vehicle_sysid)
        else:
            log.warning(
                "no vehicle heartbeat on %s within %.1f s: running on flow alone "
                "(telemetry cue zeros) until one appears",
                m.connection,
                m.wait_vehicle_s,
            )

    def stop(self, timeout_s: float) -> None:
        self.send(messages.statustext("DINO companion stopping", messages.mav.MAV_SEVERITY_INFO))
        self.link.stop(timeout_s)


class NoVehicle:
    """``[mavlink] enabled = false``: nothing is sent; triggers go to the event log only."""

    state = "disabled"

    def drop_summary(self) -> str | None:
        return None

    def send(self, msg: Any) -> None:
        pass

    def send_capture(self, rec: EventRecord) -> None:
        pass

    def check(self) -> None:
        pass

    def tick(self, now: float) -> None:
        pass

    def start(self, stop: threading.Event) -> None:
        log.warning("MAVLink disabled: running on flow alone, triggers go to the event log only")

    def stop(self, timeout_s: float) -> None:
        pass
