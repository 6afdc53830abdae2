"""Answers to ground-station commands and the requests we make of the autopilot.

``MAV_CMD_REQUEST_MESSAGE`` (512) addressed to us (or broadcast):
- param1 = 262 (CAMERA_CAPTURE_STATUS): ACK ACCEPTED, then the status (``image_count`` =
  triggers so far, continuing across restarts);
- param1 = 263 (CAMERA_IMAGE_CAPTURED), param2 = image index: ACK ACCEPTED and that trigger
  again from the event log, or ACK DENIED when there is no such index;
- any other message id: ACK UNSUPPORTED when addressed to us, ignored when broadcast;
- param1 not a message id, or for 263 param2 not an image index (NaN, inf, negative, huge,
  fractional; :func:`dino_explorer.companion.mavlink.validate.request_message_args`): ACK DENIED. The link
  already drops such a command (counted ``bad.COMMAND_LONG``); this is the handler's own guard.
Any other COMMAND_LONG addressed to our component gets ACK UNSUPPORTED. The handler returns
the messages to send, in order; the caller's sink sends them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mav

import dino_explorer.companion.mavlink  # noqa: F401
from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.mavlink import messages, validate

log = logging.getLogger(__name__)

STREAMS = ("ATTITUDE", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW")


class CommandHandler:
    def __init__(self, events: EventLog, ids: Callable[[], tuple[int, int]], time_boot_ms: Callable[[], int]) -> None:
        self.events = events
        self.ids = ids  # -> (our system id, our component id)
        self.time_boot_ms = time_boot_ms

    def handle(self, msg: Any) -> list[Any]:
        if msg.get_type() != "COMMAND_LONG":
            return []
        sysid, compid = self.ids()
        if msg.target_system not in (0, sysid) or msg.target_component not in (0, compid):
            return []
        to_us = msg.target_component == compid
        src_s, src_c = msg.get_srcSystem(), msg.get_srcComponent()
        ack = lambda result: messages.command_ack(msg.command, result, src_s, src_c)  # noqa: E731
        if msg.command != mav.MAV_CMD_REQUEST_MESSAGE:
            return [ack(mav.MAV_RESULT_UNSUPPORTED)] if to_us else []
        args = validate.request_message_args(msg)
        if isinstance(args, str):
            log.debug("MAV_CMD_REQUEST_MESSAGE from %d/%d denied: %s", src_s, src_c, args)
            return [ack(mav.MAV_RESULT_DENIED)] if to_us else []
        msg_id, index = args
        if msg_id == mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS:
            return [
                ack(mav.MAV_RESULT_ACCEPTED),
                messages.camera_capture_status(self.time_boot_ms(), self.events.count),
            ]
        if msg_id == mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED:
            rec = self.events.get(index)
            if rec is None:
                log.info("CAMERA_IMAGE_CAPTURED #%d requested but not in the event log", index)
                return [ack(mav.MAV_RESULT_DENIED)]
            log.info("re-sending CAMERA_IMAGE_CAPTURED #%d on request of %d/%d", index, src_s, src_c)
            return [ack(mav.MAV_RESULT_ACCEPTED), messages.camera_image_captured(rec)]
        return [ack(mav.MAV_RESULT_UNSUPPORTED)] if to_us else []


def stream_requests(target_system: int, target_component: int, rates_hz: dict[str, float]) -> list[Any]:
    """MAV_CMD_SET_MESSAGE_INTERVAL commands for the telemetry we want (rate 0: not asked)."""
    out = []
    for name in STREAMS:
        rate = rates_hz.get(name, 0.0)
        if rate > 0:
            msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
            out.append(messages.set_message_interval(target_system, target_component, msg_id, rate))
    return out
