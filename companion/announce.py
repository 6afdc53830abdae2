"""Announcing a trigger: durable event-log line first, then the MAVLink messages.

The order is the guarantee that no trigger is lost: :meth:`EventLog.append` returns only after
``fsync``, and only then are STATUSTEXT (NOTICE, ``DINO trigger #<seq> ...``) and
CAMERA_IMAGE_CAPTURED (``image_index = seq``) handed to the sink (the camera component's sink
when the daemon runs one).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from companion.eventlog import EventLog, EventRecord
from companion.mavlink import messages

log = logging.getLogger(__name__)


class Announcer:
    def __init__(self, events: EventLog, send: Callable[[Any], Any],
                 send_capture: Callable[[EventRecord], Any] | None = None) -> None:
        self.events = events
        self.send = send
        # the capture messages go out once: from the camera component when there is one
        # (companion/mavlink/camera.py), else as CAMERA_IMAGE_CAPTURED through ``send``
        self.send_capture = send_capture or (lambda rec: send(messages.camera_image_captured(rec)))

    def announce(self, rec: EventRecord) -> None:
        self.events.append(rec)
        self.send(messages.trigger_statustext(rec))
        self.send_capture(rec)
        log.info("trigger #%d at t=%.2f s: S=%.4g thr=%.4g clip=%s", rec.seq, rec.t_s, rec.score,
                 rec.threshold, rec.clip or "-")
