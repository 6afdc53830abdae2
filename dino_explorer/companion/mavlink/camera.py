"""MAVLink camera protocol for the uplink: a camera component QGroundControl finds by itself.

The component has its own id in 100-105 (the daemon itself is 192), sends its own HEARTBEAT
(type MAV_TYPE_CAMERA, autopilot INVALID) and answers what QGroundControl asks. The id is
chosen beside BlueOS's camera manager (MCM), which gives each of its streams the lowest free id
of ``--mavlink-camera-component-id-range`` (``MavlinkManager::new_component_id`` in
mavlink-camera-manager's src/lib/mavlink/manager.rs; BlueOS starts it with ``100-105``, in
core/start-blueos-core): :class:`CameraIdChooser` listens for the camera heartbeats of the
vehicle's system for ``[mavlink] camera_id_probe_s``, then takes ``camera_component_id``
(default 105, the top) if no one else uses it, else the highest free id; another camera heard
later on our id moves us to the highest free one (logged). Routers do not echo a component's
own messages back to it (mavlink-router, MAVProxy, mavp2p), so a heartbeat on our id is another's.
What QGroundControl does, from its source (src/Camera/QGCCameraManager.cc,
CameraDiscoveryStateMachine.cc, VehicleCameraControl.cc; src/VideoManager/VideoManager.cc):

1. A HEARTBEAT from the vehicle's system id and a component 100-105 (newer versions: or of type
   MAV_TYPE_CAMERA) starts discovery: MAV_CMD_REQUEST_MESSAGE(CAMERA_INFORMATION) to that
   component; retries alternate with the legacy MAV_CMD_REQUEST_CAMERA_INFORMATION (param1 = 1).
2. After CAMERA_INFORMATION (no definition file URI: a "basic" camera, no parameters):
   +0.5 s CAMERA_SETTINGS, +1 s VIDEO_STREAM_INFORMATION for stream 0 (= all; only when the
   flags have CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM), +1.5 s CAMERA_CAPTURE_STATUS, +2 s
   STORAGE_INFORMATION (storage 0); VIDEO_STREAM_STATUS for the stream it shows. Each first as
   MAV_CMD_REQUEST_MESSAGE (param2 = stream / storage id), every other retry as the legacy
   MAV_CMD_REQUEST_* command. A camera not heard for 5 s is dropped.
3. For VIDEO_STREAM_TYPE_RTPUDP it listens on ``udp://0.0.0.0:<uri>`` when the URI is a bare
   port; 4.3+ also takes a full ``udp://`` URI, but 4.0-4.2 prepend ``udp://0.0.0.0:`` to
   whatever comes, so the URI is the bare port number -- which is also what the MAVLink spec
   says for UDP ("port number (UDP port ground station should listen to)").

Each request gets a COMMAND_ACK first, then the message (the order QGroundControl and the
spec expect). Parameters are checked: a NaN/inf or out-of-range id is DENIED, an unknown
message or command UNSUPPORTED; commands addressed to other components are ignored (the
daemon's own handler at component_id answers broadcasts). The encoders are pure; the caller
sends what :meth:`CameraComponent.handle` returns as this component.
"""

from __future__ import annotations  # noqa: I001  (MAVLINK20 is set before pymavlink loads)

import logging
import math
import threading
from dataclasses import dataclass
from collections.abc import Callable
from typing import Any

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.eventlog import EventLog, EventRecord
from dino_explorer.companion.mavlink import messages

log = logging.getLogger(__name__)

VENDOR, MODEL = "DINO-Explorer", "surprise uplink"
STREAM_ID = 1  # stream ids start at 1; 0 in a request means "all"
STREAM_NAME = "DINO uplink"
STORAGE_ID = 1
FLAGS = mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM | mav.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
MAX_INDEX = 2**31 - 1  # image_index is int32
CAMERA_IDS = tuple(range(mav.MAV_COMP_ID_CAMERA, mav.MAV_COMP_ID_CAMERA6 + 1))  # 100-105, what QGroundControl tracks
# a camera id not heard for this long is free again (QGroundControl drops a camera after 5 s;
# MCM's cameras send their HEARTBEAT at 1 Hz)
CAMERA_ID_TIMEOUT_S = 10.0


class CameraIdChooser:
    """The camera component id this daemon uses (None: none yet, or all six are taken).

    Thread-safe: :meth:`heard` runs on the link's I/O thread, :meth:`current` on the loop's."""

    def __init__(self, preferred: int, probe_s: float) -> None:
        if preferred not in CAMERA_IDS:
            raise ValueError(f"camera component id {preferred} is not in {CAMERA_IDS[0]}-{CAMERA_IDS[-1]}")
        self.preferred = preferred
        self.probe_s = probe_s
        self._lock = threading.Lock()
        self._probe_end: float | None = None  # set by begin(): no id before the probe is over
        self._id: int | None = None
        self._heard: dict[int, float] = {}  # other cameras of our system: id -> last HEARTBEAT
        self._none_logged = False
        self.moves = 0

    def begin(self, now: float) -> None:
        """Start the probe (the link is open: heartbeats arrive from now on)."""
        with self._lock:
            self._probe_end = now + self.probe_s

    def heard(self, compid: int, now: float) -> None:
        """A HEARTBEAT of component ``compid`` of our system (not from us: routers do not echo)."""
        if compid not in CAMERA_IDS:
            return
        with self._lock:
            self._heard[compid] = now
            if compid == self._id:
                log.warning(
                    "camera component id %d: another camera of this system uses it too (MCM gives its "
                    "streams the lowest free id); moving to the highest free one",
                    compid,
                )
                self._id = None
                self.moves += 1
                self._choose(now)

    def current(self, now: float) -> int | None:
        with self._lock:
            if self._id is None and self._probe_end is not None and now >= self._probe_end:
                self._choose(now)
            return self._id

    def _choose(self, now: float) -> None:
        taken = {c for c, t in self._heard.items() if now - t < CAMERA_ID_TIMEOUT_S}
        free = [c for c in (self.preferred, *reversed(CAMERA_IDS)) if c not in taken]
        if not free:
            if not self._none_logged:
                self._none_logged = True
                log.error(
                    "camera component: ids %d-%d are all taken by other cameras of this system; "
                    "no camera component until one is free",
                    CAMERA_IDS[0],
                    CAMERA_IDS[-1],
                )
            return
        self._id, self._none_logged = free[0], False
        log.info("camera component id %d (other cameras of this system: %s)", self._id, sorted(taken) or "none")


@dataclass(frozen=True)
class StreamInfo:
    """The live uplink as announced: UDP port the receiver listens on, size (0 = not known
    yet: before the first camera frame), camera frame rate and target bit rate."""

    port: int
    width: int
    height: int
    fps: float
    bitrate: int


@dataclass(frozen=True)
class Storage:
    """Clip storage in MiB (the file system of the clip directory)."""

    total_mib: float
    used_mib: float
    available_mib: float


def _text(text: str, n: int) -> bytes:
    return text.encode("ascii", "replace")[:n]


def _u16(x: float) -> int:
    return max(0, min(0xFFFF, int(x)))


def heartbeat() -> mav.MAVLink_heartbeat_message:
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3)


def camera_information(
    time_boot_ms: int, stream: StreamInfo | None, firmware_version: int = 0
) -> mav.MAVLink_camera_information_message:
    # focal length / sensor size unknown (NaN); no camera definition file: a "basic" camera
    flags = FLAGS if stream is not None else mav.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
    w, h = (stream.width, stream.height) if stream is not None else (0, 0)
    return mav.MAVLink_camera_information_message(
        int(time_boot_ms) & 0xFFFFFFFF,
        list(_text(VENDOR, 32).ljust(32, b"\0")),
        list(_text(MODEL, 32).ljust(32, b"\0")),
        firmware_version,
        math.nan,
        math.nan,
        math.nan,
        _u16(w),
        _u16(h),
        0,
        flags,
        0,
        b"",
        0,
        0,
    )


def camera_settings(time_boot_ms: int) -> mav.MAVLink_camera_settings_message:
    # image mode: the captures are the trigger events; zoom and focus not applicable (NaN)
    return mav.MAVLink_camera_settings_message(
        int(time_boot_ms) & 0xFFFFFFFF, mav.CAMERA_MODE_IMAGE, math.nan, math.nan, 0
    )


def storage_information(time_boot_ms: int, st: Storage) -> mav.MAVLink_storage_information_message:
    return mav.MAVLink_storage_information_message(
        int(time_boot_ms) & 0xFFFFFFFF,
        STORAGE_ID,
        1,
        mav.STORAGE_STATUS_READY,
        float(st.total_mib),
        float(st.used_mib),
        float(st.available_mib),
        math.nan,
        math.nan,
        mav.STORAGE_TYPE_OTHER,
        _text("DINO clips", 32),
        mav.STORAGE_USAGE_FLAG_SET | mav.STORAGE_USAGE_FLAG_VIDEO,
    )


def video_stream_information(s: StreamInfo) -> mav.MAVLink_video_stream_information_message:
    return mav.MAVLink_video_stream_information_message(
        STREAM_ID,
        1,
        mav.VIDEO_STREAM_TYPE_RTPUDP,
        mav.VIDEO_STREAM_STATUS_FLAGS_RUNNING,
        float(s.fps),
        _u16(s.width),
        _u16(s.height),
        int(s.bitrate),
        0,
        0,
        _text(STREAM_NAME, 32),
        _text(str(int(s.port)), 160),
        mav.VIDEO_STREAM_ENCODING_H264,
        0,
    )


def video_stream_status(s: StreamInfo) -> mav.MAVLink_video_stream_status_message:
    return mav.MAVLink_video_stream_status_message(
        STREAM_ID,
        mav.VIDEO_STREAM_STATUS_FLAGS_RUNNING,
        float(s.fps),
        _u16(s.width),
        _u16(s.height),
        int(s.bitrate),
        0,
        0,
        0,
    )


def _param_id(x: float, hi: int) -> int | None:
    """An id carried in a float parameter: a finite whole number in [0, hi], else None."""
    if not math.isfinite(x) or x != round(x) or not 0 <= x <= hi:
        return None
    return int(x)


class CameraComponent:
    """Answers the camera protocol for one component; every call returns the messages to send."""

    def __init__(
        self,
        events: EventLog,
        ids: Callable[[], tuple[int, int | None]],
        time_boot_ms: Callable[[], int],
        stream: Callable[[], StreamInfo | None],
        storage: Callable[[], Storage],
    ) -> None:
        self.events = events
        self.ids = ids  # -> (our system id, this component's id; None: not chosen yet)
        self.time_boot_ms = time_boot_ms
        self.stream = stream  # None: no live uplink (then no video stream is advertised)
        self.storage = storage
        self.requests = 0  # answered commands, for the status line and tests
        self.denied = 0

    def heartbeat(self) -> mav.MAVLink_heartbeat_message:
        return heartbeat()

    def captured(self, rec: EventRecord) -> list[Any]:
        """A new trigger (already in the event log): its CAMERA_IMAGE_CAPTURED, sent once, from
        this component (image_count comes with CAMERA_CAPTURE_STATUS when asked for)."""
        return [messages.camera_image_captured(rec)]

    def handle(self, msg: Any) -> list[Any]:
        if msg.get_type() != "COMMAND_LONG":
            return []
        sysid, compid = self.ids()
        if compid is None or msg.target_system not in (0, sysid) or msg.target_component != compid:
            return []
        cmd = int(msg.command)
        src_s, src_c = msg.get_srcSystem(), msg.get_srcComponent()
        result, out = self._answer(cmd, float(msg.param1), float(msg.param2))
        self.requests += 1
        if result == mav.MAV_RESULT_DENIED:
            self.denied += 1
            log.info("camera: command %d (%r, %r) from %d/%d denied", cmd, msg.param1, msg.param2, src_s, src_c)
        return [messages.command_ack(cmd, result, src_s, src_c), *out]

    # ------------------------------------------------------------------ internals
    def _answer(self, cmd: int, p1: float, p2: float) -> tuple[int, list[Any]]:
        ok = mav.MAV_RESULT_ACCEPTED
        denied: tuple[int, list[Any]] = (mav.MAV_RESULT_DENIED, [])
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = _param_id(p1, 0xFFFFFF)
            if msg_id is None:
                return denied
            return self._message(msg_id, p2)
        legacy = {  # the deprecated MAV_CMD_REQUEST_* QGroundControl sends on every other retry
            mav.MAV_CMD_REQUEST_CAMERA_INFORMATION: (mav.MAVLINK_MSG_ID_CAMERA_INFORMATION, p1, 0.0),
            mav.MAV_CMD_REQUEST_CAMERA_SETTINGS: (mav.MAVLINK_MSG_ID_CAMERA_SETTINGS, p1, 0.0),
            mav.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS: (mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, p1, 0.0),
            mav.MAV_CMD_REQUEST_STORAGE_INFORMATION: (mav.MAVLINK_MSG_ID_STORAGE_INFORMATION, p2, p1),
            mav.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION: (mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, 1.0, p1),
            mav.MAV_CMD_REQUEST_VIDEO_STREAM_STATUS: (mav.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS, 1.0, p1),
        }
        if cmd in legacy:
            msg_id, do_request, arg = legacy[cmd]
            flag = _param_id(do_request, 1)
            if flag is None:
                return denied
            return (ok, []) if flag == 0 else self._message(msg_id, arg)  # 0 = "no action"
        if cmd == mav.MAV_CMD_VIDEO_START_STREAMING:  # it always runs: nothing to start
            return (ok, []) if self._stream_arg(p1) and self.stream() is not None else denied
        if cmd in (mav.MAV_CMD_VIDEO_STOP_STREAMING, mav.MAV_CMD_IMAGE_START_CAPTURE):
            # the uplink and the captures follow the surprise triggers, not a ground command
            return denied
        return mav.MAV_RESULT_UNSUPPORTED, []

    @staticmethod
    def _stream_arg(x: float) -> bool:
        return _param_id(x, 255) in (0, STREAM_ID)

    def _message(self, msg_id: int, arg: float) -> tuple[int, list[Any]]:
        ok = mav.MAV_RESULT_ACCEPTED
        denied: tuple[int, list[Any]] = (mav.MAV_RESULT_DENIED, [])
        t = self.time_boot_ms()
        if msg_id == mav.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            return ok, [camera_information(t, self.stream())]
        if msg_id == mav.MAVLINK_MSG_ID_CAMERA_SETTINGS:
            return ok, [camera_settings(t)]
        if msg_id == mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS:
            return ok, [self._capture_status()]
        if msg_id == mav.MAVLINK_MSG_ID_STORAGE_INFORMATION:
            if _param_id(arg, 255) not in (0, STORAGE_ID):
                return denied
            return ok, [storage_information(t, self.storage())]
        if msg_id == mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED:
            index = _param_id(arg, MAX_INDEX)
            rec = self.events.get(index) if index is not None else None
            if rec is None:
                return denied
            return ok, [messages.camera_image_captured(rec)]
        if msg_id in (mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, mav.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS):
            s = self.stream()
            if s is None or not self._stream_arg(arg):
                return denied
            info = msg_id == mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION
            enc = video_stream_information if info else video_stream_status
            return ok, [enc(s)]
        return mav.MAV_RESULT_UNSUPPORTED, []

    def _capture_status(self) -> mav.MAVLink_camera_capture_status_message:
        return messages.camera_capture_status(self.time_boot_ms(), self.events.count, self.storage().available_mib)
