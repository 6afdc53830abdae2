"""Field checks for every MAVLink message the daemon reads (pure functions, no I/O).

Everything from the link is hostile: a field the daemon reads must be finite and inside the
range the MAVLink spec (or physics) allows before any callback sees it. :func:`check` returns
``None`` for a usable message or a short reason; the link drops the message and counts it.
Only the fields the daemon reads are checked (a NaN in a COMMAND_LONG parameter the command
does not use is legal MAVLink: "unused / default").

- ``HEARTBEAT``: ``type`` and ``autopilot`` are members of MAV_TYPE / MAV_AUTOPILOT.
- ``ATTITUDE``: roll, pitch, yaw finite with ``|angle| <= 2 pi`` (the spec says -pi..pi; some
  stacks send yaw in 0..2 pi); rates finite with ``|rate| <= MAX_RATE_RAD_S`` (above the
  +-2000 deg/s full scale of any MEMS gyro).
- ``GLOBAL_POSITION_INT``: lat in +-90e7, lon in +-180e7 (degE7), alt and relative_alt within
  +-``MAX_ALT_MM``.
- ``SERVO_OUTPUT_RAW``: ``port`` < 16 (a real autopilot has at most 16 groups of 16 outputs).
- ``COMMAND_LONG`` addressed to us (or broadcast) with MAV_CMD_REQUEST_MESSAGE: param1 an
  integer message id in [1, 2^24 - 1]; for CAMERA_IMAGE_CAPTURED param2 an integer image index
  in [0, 2^31 - 1] (:func:`request_message_args`).

:class:`TimeOrder` is the one stateful check: ``time_boot_ms`` (``time_usec`` for
SERVO_OUTPUT_RAW) of the vehicle's telemetry must move forward; a repeat or a step back of less
than ``RESTART_MS`` is stale (a duplicate route, a replay) and dropped, a larger step back is an
autopilot restart (or the 32-bit microsecond counter wrapping) and accepted.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mav

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)

MAX_RATE_RAD_S = 40.0
MAX_ANGLE_RAD = 2 * math.pi
MAX_ALT_MM = 100_000_000  # 100 km: far beyond any dive or flight
MAX_MSG_ID = 2**24 - 1  # MAVLink 2 message ids are 24 bits
MAX_IMAGE_INDEX = 2**31 - 1  # CAMERA_IMAGE_CAPTURED.image_index is int32
MAX_SERVO_PORT = 15
RESTART_MS = 10_000

_TYPES = frozenset(v for v in mav.enums["MAV_TYPE"] if v != mav.MAV_TYPE_ENUM_END)
_AUTOPILOTS = frozenset(v for v in mav.enums["MAV_AUTOPILOT"] if v != mav.MAV_AUTOPILOT_ENUM_END)


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite_within(v: Any, bound: float) -> bool:
    return _number(v) and math.isfinite(v) and abs(v) <= bound


def _int_in(v: Any, lo: int, hi: int) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi


def integral(v: Any, lo: int, hi: int) -> int | None:
    """``v`` as an int when it is a finite whole number in [lo, hi], else None."""
    if not _number(v) or not math.isfinite(v) or v != int(v):
        return None
    i = int(v)
    return i if lo <= i <= hi else None


def heartbeat(msg: Any) -> str | None:
    if msg.type not in _TYPES:
        return f"type {msg.type!r} is not a MAV_TYPE"
    if msg.autopilot not in _AUTOPILOTS:
        return f"autopilot {msg.autopilot!r} is not a MAV_AUTOPILOT"
    return None


def attitude(msg: Any) -> str | None:
    for name in ("roll", "pitch", "yaw"):
        if not _finite_within(getattr(msg, name), MAX_ANGLE_RAD):
            return f"{name} {getattr(msg, name)!r} is not an angle"
    for name in ("rollspeed", "pitchspeed", "yawspeed"):
        if not _finite_within(getattr(msg, name), MAX_RATE_RAD_S):
            return f"{name} {getattr(msg, name)!r} is outside +-{MAX_RATE_RAD_S} rad/s"
    return None


def global_position_int(msg: Any) -> str | None:
    if not _int_in(msg.lat, -900_000_000, 900_000_000):
        return f"lat {msg.lat!r} is outside +-90 deg"
    if not _int_in(msg.lon, -1_800_000_000, 1_800_000_000):
        return f"lon {msg.lon!r} is outside +-180 deg"
    for name in ("alt", "relative_alt"):
        if not _int_in(getattr(msg, name), -MAX_ALT_MM, MAX_ALT_MM):
            return f"{name} {getattr(msg, name)!r} is outside +-{MAX_ALT_MM} mm"
    return None


def servo_output_raw(msg: Any) -> str | None:
    if not _int_in(msg.port, 0, MAX_SERVO_PORT):
        return f"port {msg.port!r} is outside [0, {MAX_SERVO_PORT}]"
    return None


def request_message_args(msg: Any) -> tuple[int, int] | str:
    """``(message id, index)`` of a MAV_CMD_REQUEST_MESSAGE, or why it is unusable. The index
    is read (and checked) only for CAMERA_IMAGE_CAPTURED; otherwise it is 0."""
    msg_id = integral(msg.param1, 1, MAX_MSG_ID)
    if msg_id is None:
        return f"param1 {msg.param1!r} is not a message id"
    if msg_id != mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED:
        return msg_id, 0
    index = integral(msg.param2, 0, MAX_IMAGE_INDEX)
    if index is None:
        return f"param2 {msg.param2!r} is not an image index"
    return msg_id, index


def for_component(msg: Any, ours: tuple[int, int]) -> bool:
    """A command addressed to our system and component, or broadcast to either."""
    return msg.target_system in (0, ours[0]) and msg.target_component in (0, ours[1])


def command_long(msg: Any, ours: tuple[int, int]) -> str | None:
    if msg.command != mav.MAV_CMD_REQUEST_MESSAGE or not for_component(msg, ours):
        return None  # parameters we never read are the recipient's business
    got = request_message_args(msg)
    return got if isinstance(got, str) else None


_CHECKS = {
    "HEARTBEAT": heartbeat,
    "ATTITUDE": attitude,
    "GLOBAL_POSITION_INT": global_position_int,
    "SERVO_OUTPUT_RAW": servo_output_raw,
}


def check(msg: Any, ours: tuple[int, int]) -> str | None:
    """Why ``msg`` cannot be used (None: it can). ``ours``: our (system id, component id)."""
    mtype = msg.get_type()
    if mtype == "COMMAND_LONG":
        return command_long(msg, ours)
    fn = _CHECKS.get(mtype)
    return fn(msg) if fn is not None else None


def boot_ms(msg: Any) -> int | None:
    """The sender's boot time of a telemetry message in ms (None: the message has none)."""
    if msg.get_type() == "SERVO_OUTPUT_RAW":
        return int(msg.time_usec) // 1000
    t = getattr(msg, "time_boot_ms", None)
    return int(t) if isinstance(t, int) else None


class TimeOrder:
    """Per message type: the sender's boot time must move forward (see the module doc)."""

    def __init__(self, restart_ms: int = RESTART_MS) -> None:
        self.restart_ms = restart_ms
        self._last: dict[str, int] = {}

    def check(self, mtype: str, t_ms: int) -> str | None:
        last = self._last.get(mtype)
        if last is not None and last - self.restart_ms < t_ms <= last:
            return f"time {t_ms} ms is not after {last} ms"
        self._last[mtype] = t_ms
        return None
