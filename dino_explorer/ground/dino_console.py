"""What the DINO MAVProxy module knows about the daemon, and the lines it prints (pure, no I/O).

The daemon announces trigger ``n`` with STATUSTEXT ``DINO trigger #n S=<score> thr=<thr>``
(its component, 192 by default) and CAMERA_IMAGE_CAPTURED with ``image_index = n``, the
trigger frame's ``time_boot_ms`` / ``time_utc`` and the clip's ``file_url`` (from the camera
component when it runs one, from 192 when that answers a request). It streams
NAMED_VALUE_FLOAT ``SURPRISE`` and, about once a second, ``SURP_THR`` and ``BSR``.
:class:`DinoState` merges these: one line per trigger index when its CAMERA_IMAGE_CAPTURED
arrives (with the score and threshold of its STATUSTEXT, ``?`` when that was lost), and a gap
tracker (:class:`dino_explorer.ground.gaps.IndexTracker`, the project's ground station's) that knows which
indices are missing -- from the first one heard up to the highest one seen in either message
(a STATUSTEXT counts once its capture is ``grace_s`` late) or in CAMERA_CAPTURE_STATUS's
``image_count`` -- and which to ask for again, bounded. Older triggers are asked for by hand.
Everything from the link is checked: a non-finite value, an index outside int32 or a
garbled text is dropped and counted, never fatal.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from dino_explorer.ground.gaps import IndexTracker

TRIGGER_RE = re.compile(r"^DINO trigger #(\d{1,10}) S=(\S+) thr=(\S+)$")
MAX_INDEX = 2**31 - 1


@dataclass(frozen=True)
class TriggerText:
    index: int
    score: str  # as the daemon formatted it (%.4g)
    threshold: str


@dataclass(frozen=True)
class Capture:
    index: int
    time_boot_ms: int
    time_utc_us: int
    file_url: str
    source: tuple[int, int]  # (system, component) it came from


def text_of(field: Any) -> str:
    """A MAVLink char[] field as text (pymavlink gives str or bytes), NULs stripped."""
    if isinstance(field, (bytes, bytearray)):
        field = field.decode("ascii", "replace")
    return str(field).split("\x00", 1)[0]


def parse_trigger_text(text: str) -> TriggerText | None:
    m = TRIGGER_RE.match(text.strip())
    if m is None or int(m.group(1)) > MAX_INDEX:
        return None
    return TriggerText(int(m.group(1)), m.group(2), m.group(3))


def utc_text(time_utc_us: int) -> str:
    if time_utc_us <= 0:
        return "-"
    try:
        return datetime.fromtimestamp(time_utc_us / 1e6, tz=UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
    except (OverflowError, OSError, ValueError):
        return "-"


def trigger_line(cap: Capture, text: TriggerText | None, recovered: bool) -> str:
    """The console line of one trigger: time (daemon clock and UTC), score, threshold, index, clip."""
    score, thr = (text.score, text.threshold) if text is not None else ("?", "?")
    return (
        f"DINO trigger #{cap.index} t={cap.time_boot_ms / 1000.0:.3f}s utc={utc_text(cap.time_utc_us)} "
        f"S={score} thr={thr} image={cap.index} clip={cap.file_url or '-'}" + (" (recovered)" if recovered else "")
    )


class DinoState:
    def __init__(self, tracker: IndexTracker, grace_s: float = 1.5) -> None:
        self.tracker = tracker
        self.grace_s = grace_s
        self.started = False  # the first index heard sets tracker.first_index
        self.texts: dict[int, TriggerText] = {}
        self._text_t: dict[int, float] = {}  # texts whose capture has not come yet
        self.requested: set[int] = set()  # asked for by hand (dino request N)
        self.captures: dict[int, Capture] = {}
        self.surprise: float | None = None
        self.threshold: float | None = None
        self.bsr: float | None = None
        self.last_heard: float | None = None  # our clock, any message of the daemon
        self.dropped = 0  # malformed messages

    def on_text(self, text: str, now: float) -> TriggerText | None:
        """A STATUSTEXT of the daemon; returns the trigger it announces, if it is one."""
        self.last_heard = now
        if not text.startswith("DINO trigger #"):
            return None
        t = parse_trigger_text(text)
        if t is None:
            self.dropped += 1
            return None
        self._start(t.index)
        self.texts.setdefault(t.index, t)
        if t.index not in self.captures:
            self._text_t.setdefault(t.index, now)
        return t

    def _start(self, index: int) -> None:
        if not self.started:
            self.started = True
            self.tracker.first_index = index

    def settle(self, now: float) -> None:
        """A STATUSTEXT whose capture is ``grace_s`` late says the indices up to it exist (the
        capture follows its text within milliseconds on a healthy link)."""
        for index, t in list(self._text_t.items()):
            if index in self.captures:
                del self._text_t[index]
            elif now - t >= self.grace_s:
                del self._text_t[index]
                self.tracker.observe_count(index + 1)

    def due(self, now: float) -> list[int]:
        """Indices to ask for now (bounded by the tracker's tries, spacing and outstanding)."""
        self.settle(now)
        return self.tracker.due(now) if self.started else []

    def on_capture(self, msg: Any, now: float) -> str | None:
        """A CAMERA_IMAGE_CAPTURED of the daemon: the line to print when the index is new."""
        self.last_heard = now
        index, t_ms, t_us = msg.image_index, msg.time_boot_ms, msg.time_utc
        if not (0 <= index <= MAX_INDEX and t_ms >= 0 and t_us >= 0):
            self.dropped += 1
            return None
        cap = Capture(
            int(index), int(t_ms), int(t_us), text_of(msg.file_url), (msg.get_srcSystem(), msg.get_srcComponent())
        )
        self._start(cap.index)
        if cap.index < self.tracker.first_index:  # before we joined: only ever asked for by hand
            new = cap.index not in self.captures
        else:
            new = self.tracker.observe(cap.index)
        if not new:
            return None  # a copy (the live one and an answer to a request, say)
        self.captures[cap.index] = cap
        recovered = cap.index in self.tracker.recovered or cap.index in self.requested
        return trigger_line(cap, self.texts.get(cap.index), recovered)

    def on_value(self, name: str, value: float, now: float) -> None:
        self.last_heard = now
        if not math.isfinite(value):
            if name == "SURP_THR":
                self.threshold = None  # NaN = no threshold yet (extractor warming up)
            return
        if name == "SURPRISE":
            self.surprise = value
        elif name == "SURP_THR":
            self.threshold = value
        elif name == "BSR":
            self.bsr = value

    def on_capture_count(self, image_count: int) -> None:
        if self.started and 0 <= image_count <= MAX_INDEX + 1:
            self.tracker.observe_count(image_count)

    def status_line(self, now: float) -> str:
        def fmt(v: float | None) -> str:
            return "-" if v is None else f"{v:.4g}"

        heard = "never" if self.last_heard is None else f"{now - self.last_heard:.1f}s ago"
        missing = self.tracker.missing()
        miss = ",".join(str(i) for i in missing[:10]) + ("..." if len(missing) > 10 else "")
        return (
            f"DINO S={fmt(self.surprise)} thr={fmt(self.threshold)} BSR={fmt(self.bsr)} "
            f"triggers={len(self.captures)} missing=[{miss}] lost={len(self.tracker.lost)} "
            f"heard {heard}"
        )

    def clip_lines(self) -> list[str]:
        return [f"DINO clip #{c.index} {c.file_url or '(no clip)'}" for _, c in sorted(self.captures.items())]
