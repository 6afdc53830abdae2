"""Pure MAVLink encoders: each function returns a common.xml message object; nothing is sent.

Only common.xml messages are produced, because ArduPilot's router drops unknown ids. Strings
are bytes, truncated to the field sizes (NAMED_VALUE_FLOAT name 10, STATUSTEXT text 50,
CAMERA_IMAGE_CAPTURED file_url 205). The unknown position/attitude of CAMERA_IMAGE_CAPTURED
is encoded as zeros for lat/lon/alt and a NaN quaternion (MAVLink's "unknown" convention).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mav

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)
from dino_explorer.companion.eventlog import EventRecord

NAME_LEN, TEXT_LEN, URL_LEN = 10, 50, 205
CAPTURE_OK = 1


def _b(text: str, n: int) -> bytes:
    return text.encode("ascii", "replace")[:n]


def heartbeat() -> mav.MAVLink_heartbeat_message:
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
    )


def named_value_float(name: str, value: float, time_boot_ms: int) -> mav.MAVLink_named_value_float_message:
    return mav.MAVLink_named_value_float_message(int(time_boot_ms) & 0xFFFFFFFF, _b(name, NAME_LEN), float(value))


def statustext(text: str, severity: int = mav.MAV_SEVERITY_NOTICE) -> mav.MAVLink_statustext_message:
    return mav.MAVLink_statustext_message(severity, _b(text, TEXT_LEN))


def trigger_text(seq: int, score: float, threshold: float) -> str:
    return f"DINO trigger #{seq} S={score:.4g} thr={threshold:.4g}"


def trigger_statustext(rec: EventRecord) -> mav.MAVLink_statustext_message:
    return statustext(trigger_text(rec.seq, rec.score, rec.threshold), mav.MAV_SEVERITY_NOTICE)


def warning(text: str) -> mav.MAVLink_statustext_message:
    return statustext(text, mav.MAV_SEVERITY_WARNING)


def camera_image_captured(rec: EventRecord) -> mav.MAVLink_camera_image_captured_message:
    q = list(rec.q) if rec.q is not None else [math.nan] * 4
    return mav.MAVLink_camera_image_captured_message(
        int(rec.time_boot_ms) & 0xFFFFFFFF,
        int(rec.time_utc_us),
        0,  # camera_id: deprecated, the component id tells cameras apart
        int(rec.lat or 0),
        int(rec.lon or 0),
        int(rec.alt_mm or 0),
        int(rec.relative_alt_mm or 0),
        q,
        int(rec.seq),
        CAPTURE_OK,
        _b(rec.file_url, URL_LEN),
    )


def camera_capture_status(
    time_boot_ms: int, image_count: int, available_mib: float = math.nan
) -> mav.MAVLink_camera_capture_status_message:
    return mav.MAVLink_camera_capture_status_message(
        int(time_boot_ms) & 0xFFFFFFFF, 0, 0, 0.0, 0, float(available_mib), int(image_count)
    )


def command_ack(
    command: int, result: int, target_system: int, target_component: int
) -> mav.MAVLink_command_ack_message:
    return mav.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def set_message_interval(
    target_system: int, target_component: int, msg_id: int, rate_hz: float
) -> mav.MAVLink_command_long_message:
    """MAV_CMD_SET_MESSAGE_INTERVAL; ``rate_hz <= 0`` asks to stop the message (-1)."""
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
    return mav.MAVLink_command_long_message(
        target_system,
        target_component,
        mav.MAV_CMD_SET_MESSAGE_INTERVAL,
        0,
        float(msg_id),
        interval_us,
        0,
        0,
        0,
        0,
        0,
    )
