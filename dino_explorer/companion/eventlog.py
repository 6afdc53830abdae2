"""Append-only JSONL event log: one line per trigger, durable before it is announced.

Lines are events (the fields of :class:`EventRecord`) or notes about them, told apart by a
``kind`` key that events never have: ``{"kind": "clip", "seq": N, "state": S, "detail": ...}``
(S = ``written`` | ``unavailable`` | ``deleted``) and ``{"kind": "gap", "seq": N, ...}`` (a
retired sequence number).

Crash consistency (kill -9 or a power cut at any point):

- :meth:`EventLog.append` writes the line, flushes and ``fsync``\\ s it before it returns; the
  caller announces the trigger only then, so every announced trigger is on disk.
- Opening scans the file once, streamed. A torn last line (no newline, or not JSON) is cut off
  (truncate + fsync) and logged. Appends are strictly in order, so the torn line can only
  have been the next number: it is retired with a ``gap`` note and never handed out again. A
  damaged line in the middle is skipped and counted, never fatal.
- A clip is announced before it is written (``t* + w`` later). Every clip event gets one
  ``clip`` note, ``written`` or ``unavailable`` (no frames, a write error, or -- found on open --
  the daemon stopped before writing it); retention adds ``deleted``. :meth:`EventLog.get`, the
  source of the MAV_CMD_REQUEST_MESSAGE recovery answer, leaves ``file_url`` out when the clip
  file is not there and not pending.
- Bounded memory: records are not kept. :meth:`get` bisects the file by byte offset (sequence
  numbers grow with the offset); a small cache holds the most recent records.
- A full disk: the writer keeps :data:`RESERVE_BYTES` allocated in ``<log>.reserve``. A write
  that fails for want of space is undone (``ftruncate`` to the last complete line: never a torn
  line in the middle), the reserve is given up and the line written again; the reserve is taken
  back once there is room. The records of a full disk's hours fit in it (an event line is < 2
  KB) while clips give way (:mod:`dino_explorer.companion.uplink.clips`).
- One writer: an exclusive ``flock``. A second opener gets a read-only view (no repairs, no
  appends) unless it asks for ``exclusive=True`` (the daemon), which is then an error.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, BinaryIO

from dino_explorer.companion.diskreserve import NO_SPACE, DiskReserve
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.where import Where

log = logging.getLogger(__name__)

MAX_LINE = 64 * 1024  # an event line is < 2 KB; anything longer is damage
SCAN_WINDOW = 64 * 1024  # get(): bisect down to this many bytes, then read them in order
CACHE = 256  # recent records kept for get()
CLIP_STATES = ("written", "unavailable", "deleted")
RESERVE_BYTES = 512 * 1024  # kept free for the log on the file system it shares with the clips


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
    # the image regions that carried the score (dino_explorer/companion/surprise/where.py; docs/operator.md);
    # absent in lines written before it existed, and dropped on reading when it does not check out
    where: Where | None = None

    def to_json(self) -> str:
        d = asdict(self)
        d["where"] = self.where.to_dict() if self.where is not None else None
        return json.dumps(d, sort_keys=True, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict) -> EventRecord:
        d = dict(d)
        if d.get("q") is not None:
            d["q"] = tuple(d["q"])
        if d.get("where") is not None:
            try:
                d["where"] = Where.from_dict(d["where"])
            except ValueError:
                d["where"] = None  # the trigger itself stands; only the region is lost
        return cls(**d)


@dataclass(frozen=True)
class Note:
    """A non-event line: ``kind`` = ``clip`` (with ``state``) or ``gap``."""

    kind: str
    seq: int
    state: str = ""
    detail: str = ""

    def to_json(self) -> str:
        d: dict[str, Any] = {"kind": self.kind, "seq": self.seq, "detail": self.detail}
        if self.state:
            d["state"] = self.state
        return json.dumps(d, sort_keys=True)


def parse_line(raw: bytes) -> EventRecord | Note | None:
    """One complete line -> an event, a note, or None when it is not valid."""
    try:
        d = json.loads(raw)
        if not isinstance(d, dict) or not isinstance(d.get("seq"), int) or isinstance(d["seq"], bool):
            return None
        if "kind" in d:
            if d["kind"] not in ("clip", "gap") or (d["kind"] == "clip" and d.get("state") not in CLIP_STATES):
                return None
            return Note(d["kind"], d["seq"], str(d.get("state", "")), str(d.get("detail", "")))
        return EventRecord.from_dict(d)
    except (ValueError, TypeError):
        return None


def _lines(fh: BinaryIO, start: int, end: int | None = None) -> Iterator[tuple[int, int, bytes | None]]:
    """``(line_start, line_end, line)`` of the complete lines starting in ``[start, end)``;
    ``line`` is None for an over-long line. Ends at the first incomplete (torn) line."""
    if start > 0:
        fh.seek(start - 1)
        if fh.read(1) != b"\n":  # inside a line: it belongs to the previous position
            while True:
                chunk = fh.readline(MAX_LINE)
                if not chunk or chunk.endswith(b"\n"):
                    break
    else:
        fh.seek(0)
    while True:
        pos = fh.tell()
        if end is not None and pos >= end:
            return
        raw = fh.readline(MAX_LINE)
        if not raw.endswith(b"\n"):
            if len(raw) < MAX_LINE:
                return  # end of file (possibly a torn tail)
            while raw and not raw.endswith(b"\n"):  # over-long: skip to its newline
                raw = fh.readline(MAX_LINE)
            if not raw:
                return
            yield pos, fh.tell(), None
            continue
        yield pos, fh.tell(), raw


class EventLog:
    def __init__(self, path: Path | str, exclusive: bool = False, recover: Callable[[], object] | None = None) -> None:
        """``recover``: called once the writer's lock is held, before the log settles what
        became of each announced clip (the daemon finishes a crash's clips from their segments
        there; a second daemon, refused the lock, never touches the first one's)."""
        self.path = Path(path)
        self._lock = threading.Lock()
        self._recent: OrderedDict[int, EventRecord] = OrderedDict()
        self._pending: set[int] = set()  # clips announced in this process, not written yet
        self.damaged = 0  # lines skipped on open
        if self.path.is_dir():
            raise UserError(f"event log {self.path}: is a directory, expected a file name")
        fh: BinaryIO | None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fh = open(self.path, "ab", buffering=0)  # unbuffered: a failed write is undone exactly
        except OSError as exc:
            if exc.errno not in (errno.EACCES, errno.EPERM, errno.EROFS) or exclusive or not self.path.is_file():
                raise UserError(f"event log {self.path}: cannot be opened for append ({exc.strerror})") from None
            fh = None  # someone else's log (e.g. the daemon's, read by a tool): read it only
        self.readonly = fh is None
        if fh is not None:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                if exclusive:
                    raise UserError(
                        f"event log {self.path}: in use by another process (two daemons on one state directory?)"
                    ) from None
                self.readonly = True
        # (readonly is set whenever fh is None; the second test tells mypy)
        self._fh: BinaryIO = open(self.path, "rb") if self.readonly or fh is None else fh
        self._size = os.fstat(self._fh.fileno()).st_size
        self.reserve = DiskReserve(self.path.with_name(self.path.name + ".reserve"), RESERVE_BYTES)
        if recover is not None and not self.readonly:
            recover()
        self.next_seq = self._open()
        if not self.readonly:
            self.reserve.keep()

    # ------------------------------------------------------------------ open: scan and repair
    def _open(self) -> int:
        last_seq, good_end, open_clips = -1, 0, {}
        written: dict[int, str] = {}  # clips whose latest note is "written" (at most the retention count)
        bad: list[tuple[int, int]] = []  # (line_no, start) of invalid complete lines
        with open(self.path, "rb") as fh:
            for n, (start, end, raw) in enumerate(_lines(fh, 0), 1):
                item = parse_line(raw) if raw is not None else None
                if raw is not None and not raw.strip():
                    good_end = end
                    continue
                if item is None or (isinstance(item, EventRecord) and item.seq <= last_seq):
                    bad.append((n, start))
                    continue
                good_end = end
                if isinstance(item, EventRecord):
                    last_seq = item.seq
                    if item.clip:
                        open_clips[item.seq] = item.clip
                elif item.kind == "gap":
                    last_seq = max(last_seq, item.seq)
                elif item.state in ("written", "unavailable"):
                    clip = open_clips.pop(item.seq, None)
                    if item.state == "written" and clip is not None:
                        written[item.seq] = clip
                    else:
                        written.pop(item.seq, None)
                elif item.state == "deleted":
                    written.pop(item.seq, None)
        cut_at = good_end  # anything after the last valid line is torn (invalid lines included)
        bad = [b for b in bad if b[1] < good_end]
        for n, _start in bad:
            log.error("event log %s: line %d is damaged; skipped", self.path, n)
        self.damaged = len(bad)
        if self.readonly:
            return last_seq + 1
        if cut_at < self._size:
            log.warning(
                "event log %s: cut a torn last line (%d bytes at offset %d, left by a crash); "
                "sequence number %d is retired",
                self.path,
                self._size - cut_at,
                cut_at,
                last_seq + 1,
            )
            os.truncate(self.path, cut_at)
            self._size = cut_at
            last_seq += 1
            self._write(Note("gap", last_seq, detail="torn line cut on open").to_json())
        elif self._size == 0:
            _fsync_dir(self.path.parent)  # a new log: its directory entry is durable too
        self._settle(open_clips, written)
        return last_seq + 1

    def _settle(self, open_clips: dict[int, str], written: dict[int, str]) -> None:
        """Clips announced by an earlier run without a written/unavailable note, and written clips
        whose file is gone without a "deleted" note (a stop between retention's unlink and its note)."""
        for seq, clip in sorted(written.items()):
            if not Path(clip).is_file():
                self._write(Note("clip", seq, "deleted", "missing on open (retention interrupted)").to_json())
        lost = 0
        for seq, clip in sorted(open_clips.items()):
            if Path(clip).is_file():
                self._write(Note("clip", seq, "written", "found on open").to_json())
            else:
                lost += 1
                self._write(
                    Note("clip", seq, "unavailable", "the daemon stopped before the clip was written").to_json()
                )
        if lost:
            log.warning("event log %s: %d announced clip(s) were never written (marked unavailable)", self.path, lost)

    # ------------------------------------------------------------------ writing
    def _write(self, line: str) -> None:
        if self.readonly:
            raise UserError(f"event log {self.path}: opened read-only (in use by another process)")
        data = (line + "\n").encode("utf-8")
        fd = self._fh.fileno()
        try:
            self._write_all(fd, data)
        except OSError as exc:
            os.ftruncate(fd, self._size)  # what got out of the line goes: no torn line in the middle
            if exc.errno not in NO_SPACE or not self.reserve.release():
                raise
            self._write_all(fd, data)
        os.fsync(fd)
        self._size += len(data)
        if self.reserve.used:
            self.reserve.keep()

    def _write_all(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]

    def append(self, rec: EventRecord) -> None:
        """Write ``rec`` durably (flush + fsync) before returning."""
        with self._lock:
            if rec.seq != self.next_seq:
                raise ValueError(f"event seq {rec.seq} out of order, expected {self.next_seq}")
            self._write(rec.to_json())
            self.next_seq += 1
            if rec.clip:
                self._pending.add(rec.seq)
            self._remember(rec)

    def mark_clip(self, seq: int, state: str, detail: str = "") -> None:
        """Record what became of the clip of event ``seq`` (one of :data:`CLIP_STATES`)."""
        if state not in CLIP_STATES:
            raise ValueError(f"clip state {state!r}; valid: {', '.join(CLIP_STATES)}")
        with self._lock:
            self._write(Note("clip", seq, state, detail).to_json())
            self._pending.discard(seq)

    # ------------------------------------------------------------------ reading
    def _remember(self, rec: EventRecord) -> None:
        self._recent[rec.seq] = rec
        self._recent.move_to_end(rec.seq)
        while len(self._recent) > CACHE:
            self._recent.popitem(last=False)

    def get(self, seq: int) -> EventRecord | None:
        """The event ``seq`` as it should be re-announced: ``file_url`` is left out when its
        clip is neither on disk nor still to be written."""
        with self._lock:
            rec = self._recent.get(seq)
            if rec is None:
                rec = self._find(seq)
                if rec is not None:
                    self._remember(rec)
            pending = seq in self._pending
        if rec is not None and rec.file_url and not pending and not (rec.clip and Path(rec.clip).is_file()):
            return replace(rec, file_url="")
        return rec

    def _find(self, seq: int) -> EventRecord | None:
        if seq < 0 or seq >= self.next_seq:
            return None
        size = self._size if not self.readonly else os.path.getsize(self.path)
        with open(self.path, "rb") as fh:
            lo, hi = 0, size
            while hi - lo > SCAN_WINDOW:
                mid = (lo + hi) // 2
                hit = next(((e, r) for _s, e, r in _events(fh, mid, hi)), None)
                if hit is None or hit[1].seq > seq:
                    hi = mid  # no event starts in [mid, hit): ours starts before mid
                elif hit[1].seq == seq:
                    return hit[1]
                else:
                    lo = hit[0]
            for _s, _e, rec in _events(fh, lo, hi):
                if rec.seq >= seq:
                    return rec if rec.seq == seq else None
        return None

    def iter_records(self) -> Iterator[EventRecord]:
        """Every event in the file, in order (streamed); as on open, a line whose number does not
        follow the one before is damage and skipped."""
        last = -1
        with open(self.path, "rb") as fh:
            for _s, _e, raw in _lines(fh, 0):
                item = parse_line(raw) if raw else None
                if isinstance(item, Note) and item.kind == "gap":
                    last = max(last, item.seq)  # a retired number: an event of it is damage
                elif isinstance(item, EventRecord) and item.seq > last:
                    last = item.seq
                    yield item

    def iter_notes(self) -> Iterator[Note]:
        with open(self.path, "rb") as fh:
            for _s, _e, raw in _lines(fh, 0):
                item = parse_line(raw) if raw else None
                if isinstance(item, Note):
                    yield item

    @property
    def count(self) -> int:
        """Triggers so far (image_count): the next sequence number."""
        return self.next_seq

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._fh.closed:
            if not self.readonly:
                self._fh.flush()
                os.fsync(self._fh.fileno())
            self._fh.close()


def _events(fh: BinaryIO, start: int, end: int | None) -> Iterator[tuple[int, int, EventRecord]]:
    for s, e, raw in _lines(fh, start, end):
        item = parse_line(raw) if raw else None
        if isinstance(item, EventRecord):
            yield s, e, item


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
