"""Append-only JSONL event log: one line per trigger, durable before it is announced.

Each :meth:`EventLog.append` writes the line, flushes and ``fsync``\\ s the file before it
returns, so a trigger that went out over MAVLink is always on disk. On open the sequence
continues from the last line (a torn last line from a power cut is ignored with a warning).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from companion.errors import UserError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EventRecord:
    """A trigger as logged and announced. Times: ``t_s`` since daemon start (the trigger
    frame), ``time_boot_ms`` the same in ms, ``time_utc_us`` wall clock of that frame."""

    seq: int
    t_s: float
    time_boot_ms: int
    time_utc_us: int
    score: float
    raw: float
    threshold: float
    sample_index: int
    confirmed_t_s: float
    lat: int | None = None  # degE7
    lon: int | None = None
    alt_mm: int | None = None
    relative_alt_mm: int | None = None
    q: tuple[float, float, float, float] | None = None
    clip: str = ""
    file_url: str = ""
    extra: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict) -> "EventRecord":
        d = dict(d)
        if d.get("q") is not None:
            d["q"] = tuple(d["q"])
        return cls(**d)


class EventLog:
    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"event log {self.path}: cannot create its directory ({exc.strerror})") from None
        self.records: list[EventRecord] = self._read()
        self.next_seq = self.records[-1].seq + 1 if self.records else 0
        try:
            self._fh = open(self.path, "a", encoding="utf-8")
        except OSError as exc:
            raise UserError(f"event log {self.path}: cannot be opened for append ({exc.strerror})") from None

    def _read(self) -> list[EventRecord]:
        if not self.path.exists():
            return []
        out: list[EventRecord] = []
        lines = self.path.read_text(encoding="utf-8").splitlines()
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                out.append(EventRecord.from_dict(json.loads(line)))
            except (ValueError, TypeError) as exc:
                if n == len(lines):
                    log.warning("event log %s: ignoring torn last line %d (%s)", self.path, n, exc)
                    continue
                raise UserError(f"event log {self.path}: line {n} is not a valid event ({exc})") from None
        return out

    def append(self, rec: EventRecord) -> None:
        """Write ``rec`` durably (flush + fsync) before returning."""
        if rec.seq != self.next_seq:
            raise ValueError(f"event seq {rec.seq} out of order, expected {self.next_seq}")
        self._fh.write(rec.to_json() + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records.append(rec)
        self.next_seq += 1

    def get(self, seq: int) -> EventRecord | None:
        if self.records and 0 <= seq - self.records[0].seq < len(self.records):
            rec = self.records[seq - self.records[0].seq]
            if rec.seq == seq:
                return rec
        return next((r for r in self.records if r.seq == seq), None)

    @property
    def count(self) -> int:
        """Triggers so far (image_count): the next sequence number."""
        return self.next_seq

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
