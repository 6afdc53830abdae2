"""Announcing a trigger: durable event-log line first, then the MAVLink messages.

:meth:`Announcer.trigger` turns one extractor trigger into its :class:`EventRecord` (sequence
number from the log, the clip that will hold it and its URL, the vehicle's pose at the trigger
time, UTC from the daemon's wall-clock origin) and announces it. The order is the guarantee
that no trigger is lost: :meth:`EventLog.append` returns only after ``fsync``, and only then
are STATUSTEXT (NOTICE, ``DINO trigger #<seq> ...``) and CAMERA_IMAGE_CAPTURED
(``image_index = seq``) encoded (:mod:`companion.mavlink.messages`) and handed to the sink
(the capture to the camera component's sink when the daemon runs one). What a sink fails to
send, the ground station asks for again by index (companion/mavlink/commands.py).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from companion.eventlog import EventLog, EventRecord
from companion.mavlink import messages
from companion.mavlink.telemetry import Position
from companion.surprise.extractor import Trigger
from companion.surprise.where import Where

log = logging.getLogger(__name__)

Quaternion = tuple[float, float, float, float]
# (seq, trigger time) -> (clip path, its URL); "" where no clip is written / served
ClipFor = Callable[[int, float], tuple[str, str]]
PoseAt = Callable[[float], tuple[Quaternion | None, Position | None]]


def no_clip(_seq: int, _t_s: float) -> tuple[str, str]:
    return "", ""


def no_pose(_t_s: float) -> tuple[Quaternion | None, Position | None]:
    return None, None


class Announcer:
    def __init__(
        self,
        events: EventLog,
        send: Callable[[Any], Any],
        send_capture: Callable[[EventRecord], Any] | None = None,
        clip_for: ClipFor = no_clip,
        pose_at: PoseAt = no_pose,
        wall0: float = 0.0,
    ) -> None:
        self.events = events
        self.send = send
        # the capture messages go out once: from the camera component when there is one
        # (companion/mavlink/vehicle.py), else as CAMERA_IMAGE_CAPTURED through ``send``
        self.send_capture = send_capture or (lambda rec: send(messages.camera_image_captured(rec)))
        self.clip_for = clip_for
        self.pose_at = pose_at
        self.wall0 = wall0  # wall-clock time (s since the epoch) of daemon time 0

    def record(self, trig: Trigger, confirmed_t: float, where: Where | None = None) -> EventRecord:
        """The event record of a trigger confirmed at ``confirmed_t`` (daemon clock); ``where``:
        the image regions of its step (companion/surprise/where.py)."""
        seq = self.events.next_seq
        clip, url = self.clip_for(seq, trig.t_s)
        q, pos = self.pose_at(trig.t_s)
        return EventRecord(
            seq=seq,
            t_s=trig.t_s,
            time_boot_ms=int(trig.t_s * 1000),
            time_utc_us=int((self.wall0 + trig.t_s) * 1e6),
            score=trig.score,
            raw=trig.raw,
            threshold=trig.threshold,
            sample_index=trig.index,
            confirmed_t_s=confirmed_t,
            lat=pos.lat if pos else None,
            lon=pos.lon if pos else None,
            alt_mm=pos.alt_mm if pos else None,
            relative_alt_mm=pos.relative_alt_mm if pos else None,
            q=q,
            clip=clip,
            file_url=url,
            where=where,
        )

    def trigger(self, trig: Trigger, confirmed_t: float, where: Where | None = None) -> EventRecord:
        rec = self.record(trig, confirmed_t, where)
        self.announce(rec)
        return rec

    def announce(self, rec: EventRecord) -> None:
        self.events.append(rec)
        self.send(messages.trigger_statustext(rec))
        self.send_capture(rec)
        log.info(
            "trigger #%d at t=%.2f s: S=%.4g thr=%.4g clip=%s",
            rec.seq,
            rec.t_s,
            rec.score,
            rec.threshold,
            rec.clip or "-",
        )
