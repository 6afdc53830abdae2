"""Announcing a trigger: open the event, write the durable event-log line, then the MAVLink messages.

:meth:`Announcer.trigger` is the trigger path, one explicit step after another: it opens the
event on the video side (``open_event``: the uplink's full-rate window around the trigger and the
clip that will hold it, :meth:`dino_explorer.companion.services.VideoPath.open_event`), builds the trigger's
:class:`EventRecord` (:func:`event_record`, a pure function: sequence number from the log, that
clip and its URL, the vehicle's pose at the trigger time, UTC from the daemon's wall-clock
origin) and announces it. The order is the guarantee that no trigger is lost:
:meth:`EventLog.append` returns only after ``fsync``, and only then are STATUSTEXT (NOTICE,
``DINO trigger #<seq> ...``) and CAMERA_IMAGE_CAPTURED (``image_index = seq``) encoded
(:mod:`dino_explorer.companion.mavlink.messages`) and handed to the sink (the capture to the camera
component's sink when the daemon runs one). What a sink fails to send, the ground station asks
for again by index (dino_explorer/companion/mavlink/commands.py).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dino_explorer.companion.eventlog import EventLog, EventRecord
from dino_explorer.companion.mavlink import messages
from dino_explorer.companion.mavlink.telemetry import Position
from dino_explorer.companion.surprise.extractor import Trigger
from dino_explorer.companion.surprise.where import Where

log = logging.getLogger(__name__)

Quaternion = tuple[float, float, float, float]
PoseAt = Callable[[float], tuple[Quaternion | None, Position | None]]


@dataclass(frozen=True)
class EventClip:
    """The clip that will hold an event and its URL; "" where none is written / served."""

    path: str = ""
    url: str = ""


# (seq, trigger time) -> its clip, after opening the uplink's window around it and scheduling it
OpenEvent = Callable[[int, float], EventClip]


def no_video(_seq: int, _t_s: float) -> EventClip:
    """No video side (tests, benchmarks of the announcement alone): nothing to open."""
    return EventClip()


def no_pose(_t_s: float) -> tuple[Quaternion | None, Position | None]:
    return None, None


class Announcer:
    def __init__(
        self,
        events: EventLog,
        send: Callable[[Any], Any],
        send_capture: Callable[[EventRecord], Any] | None = None,
        open_event: OpenEvent = no_video,
        pose_at: PoseAt = no_pose,
        wall0: float = 0.0,
    ) -> None:
        self.events = events
        self.send = send
        # the capture messages go out once: from the camera component when there is one
        # (dino_explorer/companion/mavlink/vehicle.py), else as CAMERA_IMAGE_CAPTURED through ``send``
        self.send_capture = send_capture or (lambda rec: send(messages.camera_image_captured(rec)))
        self.open_event = open_event
        self.pose_at = pose_at
        self.wall0 = wall0  # wall-clock time (s since the epoch) of daemon time 0

    def trigger(self, trig: Trigger, confirmed_t: float, where: Where | None = None) -> EventRecord:
        """The trigger path for a trigger confirmed at ``confirmed_t`` (daemon clock): open the
        event on the video side, record it, announce it; ``where``: the image regions of its step
        (dino_explorer/companion/surprise/where.py)."""
        seq = self.events.next_seq
        clip = self.open_event(seq, trig.t_s)  # side effect: the full-rate window, the clip scheduled
        q, pos = self.pose_at(trig.t_s)
        rec = event_record(trig, confirmed_t, seq, clip, q, pos, self.wall0, where)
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


def event_record(
    trig: Trigger,
    confirmed_t: float,
    seq: int,
    clip: EventClip,
    q: Quaternion | None,
    pos: Position | None,
    wall0: float,
    where: Where | None = None,
) -> EventRecord:
    """The event record of trigger ``seq``, confirmed at ``confirmed_t``; ``wall0``: wall-clock
    time (s since the epoch) of daemon time 0."""
    return EventRecord(
        seq=seq,
        t_s=trig.t_s,
        time_boot_ms=int(trig.t_s * 1000),
        time_utc_us=int((wall0 + trig.t_s) * 1e6),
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
        clip=clip.path,
        file_url=clip.url,
        where=where,
    )
