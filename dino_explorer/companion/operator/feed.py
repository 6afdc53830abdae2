"""What the operator page and the Cockpit socket show, kept by the daemon loop, read by HTTP threads.

The daemon loop pushes each analysis step (:meth:`OperatorFeed.step`), each announced trigger
with its marked thumbnail (:meth:`OperatorFeed.trigger`, called right after the MAVLink messages
went out) and, at the status rate, the link/camera/encoder status (:meth:`OperatorFeed.status`).
HTTP threads read copies under one lock (:meth:`snapshot`, :meth:`thumbnail`, :meth:`values`).
Everything is bounded: the trace ring, the recent triggers, their thumbnails. The one action,
resending the last captures, is queued (at most one batch waiting) and carried out by the daemon
loop (:meth:`take_resend`), which owns the MAVLink link.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections import OrderedDict, deque
from pathlib import Path
from typing import Any

from dino_explorer.companion.eventlog import EventLog, EventRecord

log = logging.getLogger(__name__)

TRACE_LEN = 900  # analysis steps kept for the trace (3 min at 5 Hz)
RECENT = 30  # triggers listed
THUMBS = 64  # thumbnails kept (JPEG, ~10 kB each)
RESEND_MAX = 20  # captures one action may resend
CLIP_RE = re.compile(
    r"^event_[0-9]{1,12}\.mp4$"
)  # what the clip writer names (dino_explorer/companion/uplink/clips.py)


def _num(x: float) -> float | None:
    """A finite float for JSON, None (``null``) otherwise."""
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else None


def trigger_view(rec: EventRecord) -> dict[str, Any]:
    """The public fields of a trigger, as the page shows them."""
    name = Path(rec.clip).name if rec.clip else ""
    return {
        "seq": rec.seq,
        "t_s": _num(rec.t_s),
        "utc_ms": rec.time_utc_us // 1000,
        "score": _num(rec.score),
        "threshold": _num(rec.threshold),
        "clip": name if CLIP_RE.match(name) else "",
        "where": rec.where.to_dict() if rec.where is not None else None,
    }


class OperatorFeed:
    def __init__(self, events: EventLog, clips_dir: Path, info: dict[str, str]) -> None:
        """``info``: fixed facts shown on the page (encoder, motion, score: names from the config)."""
        self.clips_dir = clips_dir
        self.info = dict(info)
        self.closed = threading.Event()  # set at shut-down: open sockets end
        self._lock = threading.Lock()
        self._trace: deque[tuple[int, float | None, float | None, float | None, float | None]] = deque(maxlen=TRACE_LEN)
        self._recent: deque[dict[str, Any]] = deque(maxlen=RECENT)
        self._thumbs: OrderedDict[int, bytes] = OrderedDict()
        self._status: dict[str, Any] = {}
        self._resend: list[int] | None = None
        self.count = events.count  # triggers so far (continues across restarts)
        for rec in events.iter_records():  # streamed; the deque keeps the last RECENT
            self._recent.append(trigger_view(rec))

    # ------------------------------------------------------------------ written by the daemon loop
    def step(self, index: int, t_s: float, s: float, smoothed: float, threshold: float) -> None:
        with self._lock:
            self._trace.append((index, _num(t_s), _num(s), _num(smoothed), _num(threshold)))

    def trigger(self, rec: EventRecord, thumb: bytes | None) -> None:
        view = trigger_view(rec)
        with self._lock:
            self._recent.append(view)
            self.count = max(self.count, rec.seq + 1)
            if thumb:
                self._thumbs[rec.seq] = thumb
                while len(self._thumbs) > THUMBS:
                    self._thumbs.popitem(last=False)

    def status(self, **fields: Any) -> None:
        with self._lock:
            self._status = {k: (_num(v) if isinstance(v, float) else v) for k, v in fields.items()}

    def take_resend(self) -> list[int]:
        """The sequence numbers an operator asked to resend (once), oldest first."""
        with self._lock:
            out, self._resend = self._resend or [], None
        return out

    def close(self) -> None:
        self.closed.set()

    # ------------------------------------------------------------------ read by HTTP threads
    def snapshot(self, since: int) -> dict[str, Any]:
        """Trace points of steps after ``since``, the recent triggers (newest first), the status."""
        with self._lock:
            trace = [list(p) for p in self._trace if p[0] > since]
            recent = [dict(v) for v in reversed(self._recent)]
            thumbs = set(self._thumbs)
            status = dict(self._status)
            count = self.count
        for v in recent:
            v["thumb"] = v["seq"] in thumbs
            v["clip_ready"] = bool(v["clip"]) and (self.clips_dir / v["clip"]).is_file()
        step = self._trace[-1][0] if self._trace else -1  # lower than ``since``: the daemon restarted
        return {"step": step, "trace": trace, "triggers": recent, "count": count, "status": status, "info": self.info}

    def values(self) -> dict[str, float | int | str | None]:
        """The Cockpit socket's variables: the latest smoothed surprise and its threshold (what the
        extractor compares), the trigger count, the MAVLink link state."""
        with self._lock:
            last = self._trace[-1] if self._trace else None
            count = self.count
            link = self._status.get("link")
        return {
            "surprise": last[3] if last else None,
            "threshold": last[4] if last else None,
            "triggers": count,
            "link": link if isinstance(link, str) else None,
        }

    def thumbnail(self, seq: int) -> bytes | None:
        with self._lock:
            return self._thumbs.get(seq)

    def request_resend(self, last: int) -> list[int] | None:
        """Queue the last ``last`` (1..RESEND_MAX) captures; None while a batch still waits."""
        with self._lock:
            if self._resend is not None:
                return None
            n = max(1, min(RESEND_MAX, last))
            self._resend = list(range(max(0, self.count - n), self.count))
            return list(self._resend)
