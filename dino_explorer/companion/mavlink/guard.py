"""Who the daemon listens to, and the counts of what it dropped (pure bookkeeping, no I/O).

:class:`Sources`: the vehicle is the (system id, component id) of the first autopilot
HEARTBEAT (``autopilot != MAV_AUTOPILOT_INVALID``, a vehicle ``type``: not a GCS, onboard
controller or camera; with ``[mavlink] system_id`` set, only an autopilot of that system). The
link stays locked onto it for the life of the process. Then, by message:

- a message addressed to someone (it has a ``target_system`` field: COMMAND_LONG, requests) is
  accepted only from ``allowed_sysids``; empty (the default) means the vehicle's own system id
  (its other components: BlueOS, an onboard MAVProxy) and 255, the usual GCS;
- any other message (telemetry: ATTITUDE, GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW, ...) only
  from the vehicle; before the lock, none;
- HEARTBEAT: the link reads every autopilot heartbeat to find the vehicle; callbacks get those
  of the vehicle and of allowed systems.

Without signing a source id is only a claim; ``[mavlink] signing_key_file`` makes it proof.

:class:`DropCounts` counts dropped messages as ``reason.TYPE`` (``bad.ATTITUDE``,
``foreign.COMMAND_LONG``, ``stale.ATTITUDE``, ``error.COMMAND_LONG`` for a callback that raised)
or as a frame-level reason (``junk``, ``crc``, ``truncated``, ``unsigned``, ``badsig``;
``oldstamp``: signed with our key but a minute or more behind our signing clock, see signing.py).

:class:`RejectReport`: rejected frames reach the log as one summary line per ``period_s`` at
most (the first at once), never one per frame: radio noise or an attacker sending 20,000 frames
adds a handful of lines, not megabytes on the vehicle's SD card.
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import Any

from pymavlink.dialects.v20 import common as mav

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)

GCS_SYSID = 255
NOT_VEHICLE_TYPES = frozenset({mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_CAMERA})
SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED
MARKER_V2 = 0xFD


def is_autopilot_heartbeat(msg: Any) -> bool:
    return msg.autopilot != mav.MAV_AUTOPILOT_INVALID and msg.type not in NOT_VEHICLE_TYPES


def is_request(msg: Any) -> bool:
    return "target_system" in getattr(msg, "_fieldnames", ())


class Sources:
    def __init__(self, allowed_sysids: tuple[int, ...] = (), vehicle_sysid: int = 0) -> None:
        self.allowed_sysids = frozenset(allowed_sysids)
        self.want_sysid = vehicle_sysid  # 0: the first autopilot
        self.vehicle: tuple[int, int] | None = None

    def lock(self, msg: Any) -> str:
        """An autopilot HEARTBEAT: ``"locked"`` (the first one: this is the vehicle now),
        ``"vehicle"`` (from it), or ``"foreign"`` (another autopilot)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.vehicle is None:
            if self.want_sysid and src[0] != self.want_sysid:
                return "foreign"
            self.vehicle = src
            return "locked"
        return "vehicle" if src == self.vehicle else "foreign"

    def command_sender(self, sysid: int) -> bool:
        if self.allowed_sysids:
            return sysid in self.allowed_sysids
        own = self.vehicle[0] if self.vehicle is not None else self.want_sysid
        return sysid == GCS_SYSID or (own != 0 and sysid == own)

    def from_vehicle(self, msg: Any) -> bool:
        return self.vehicle is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == self.vehicle

    def accepts(self, msg: Any) -> bool:
        """Whether a (well-formed) message comes from a source it may come from."""
        if is_request(msg):
            return self.command_sender(msg.get_srcSystem())
        if self.from_vehicle(msg):
            return True
        return msg.get_type() == "HEARTBEAT" and self.command_sender(msg.get_srcSystem())


def frame_reason(msg: Any) -> str:
    """Drop reason of a pymavlink ``BAD_DATA`` message."""
    reason = str(getattr(msg, "reason", ""))
    data = bytes(getattr(msg, "data", b""))
    if "signature" in reason:
        signed = len(data) > 2 and data[0] == MARKER_V2 and data[2] & SIGNED_FLAG
        return "badsig" if signed else "unsigned"
    if "CRC" in reason:
        return "crc"
    if "truncated" in reason:
        return "truncated"
    return "junk"


class DropCounts:
    """Thread-safe counters: the I/O thread adds, the status line reads."""

    def __init__(self) -> None:
        self._n: Counter[str] = Counter()
        self._lock = threading.Lock()

    def add(self, reason: str, mtype: str | None = None) -> int:
        """Count one drop; returns how many of this kind so far."""
        key = f"{reason}.{mtype}" if mtype else reason
        with self._lock:
            self._n[key] += 1
            return self._n[key]

    def get(self, key: str) -> int:
        with self._lock:
            return self._n[key]

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return dict(self._n)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._n.values())

    def summary(self, top: int = 4) -> str:
        """``0`` or ``57(junk:40,foreign.HEARTBEAT:12,bad.ATTITUDE:3,+2)``: the total, the
        ``top`` largest kinds and how many more kinds there are."""
        with self._lock:
            items = self._n.most_common()
        total = sum(n for _k, n in items)
        if not total:
            return "0"
        parts = [f"{k}:{n}" for k, n in items[:top]]
        if len(items) > top:
            parts.append(f"+{len(items) - top}")
        return f"{total}({','.join(parts)})"


class RejectReport:
    """Rejected frames since the last report; :meth:`add` returns the report's text when one is
    due (the first rejection, then at most one per ``period_s``), else None."""

    def __init__(self, period_s: float = 60.0) -> None:
        self.period_s = period_s
        self._since: Counter[str] = Counter()
        self._next = -float("inf")
        self._last = -float("inf")

    def add(self, reason: str, now: float) -> str | None:
        self._since[reason] += 1
        if now < self._next:
            return None
        span = now - self._last
        total = sum(self._since.values())
        kinds = ",".join(f"{k}:{n}" for k, n in self._since.most_common())
        text = f"{total} frame(s) ({kinds})" + (f" in the last {span:.0f} s" if span != float("inf") else "")
        self._since.clear()
        self._last, self._next = now, now + self.period_s
        return text
