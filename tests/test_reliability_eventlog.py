"""Event log crash consistency (torn tails, retired numbers, clip notes, bounded memory) and
durable clips. The kill -9 test with real daemon processes is tests/test_reliability_kill.py."""

from __future__ import annotations

import gc
import json
import logging
import os
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eventlog import CACHE, EventLog, EventRecord
from dino_explorer.companion.uplink.clips import ClipWriter, write_mp4
from dino_explorer.companion.uplink.h264 import EncodedFrame, H264Encoder
from dino_explorer.companion.uplink.ring import FrameRing


def rec(seq: int, **kw) -> EventRecord:
    base = dict(
        seq=seq,
        t_s=10.0 + seq,
        time_boot_ms=10_000 + 1000 * seq,
        time_utc_us=1_700_000_000_000_000,
        score=0.5,
        raw=0.6,
        threshold=0.25,
        sample_index=100 + seq,
        confirmed_t_s=10.1 + seq,
    )
    base.update(kw)
    return EventRecord(**base)


def lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


@pytest.mark.parametrize(
    "tail",
    [
        rec(2).to_json()[:40].encode(),  # killed mid-write: no newline
        rec(2).to_json().encode(),  # the whole line but not its newline: never fsynced
        b"\x00" * 300,  # power cut: the size grew, the data did not land
        b'{"seq": 2, "t_s": 1\n',  # an invalid last line with its newline
    ],
)
def test_torn_tail_is_cut_logged_and_its_number_retired(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, tail: bytes
) -> None:
    path = tmp_path / "events.jsonl"
    good = (rec(0).to_json() + "\n" + rec(1).to_json() + "\n").encode()
    path.write_bytes(good + tail)
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.eventlog"):
        log = EventLog(path)
    assert any(
        "cut a torn last line" in r.getMessage() and f"{len(tail)} bytes" in r.getMessage() for r in caplog.records
    )
    assert log.next_seq == 3  # 2 may have been on its way out: retired, not reused
    log.append(rec(3))
    log.close()
    on_disk = lines(path)
    assert on_disk[:2] == [json.loads(rec(0).to_json()), json.loads(rec(1).to_json())]
    assert on_disk[2] == {"kind": "gap", "seq": 2, "detail": "torn line cut on open"}
    assert on_disk[3]["seq"] == 3 and len(on_disk) == 4
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.eventlog"):
        again = EventLog(path)  # stable: nothing more to cut, the numbering goes on
    assert again.next_seq == 4 and not caplog.records and again.get(3) == rec(3) and again.get(2) is None
    again.close()


def test_the_old_joined_line_is_skipped_and_numbers_not_reused(tmp_path: Path) -> None:
    """Before the cut: a torn #1 with #1 appended onto it. That line is damage now, not fatal."""
    path = tmp_path / "events.jsonl"
    path.write_text(rec(0).to_json() + "\n" + rec(1).to_json()[:30] + rec(1).to_json() + "\n" + rec(2).to_json() + "\n")
    log = EventLog(path)
    assert (log.damaged, log.next_seq, log.get(2), log.get(1)) == (1, 3, rec(2), None)
    log.close()


def test_get_bisects_the_file_with_notes_between_events(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("dino_explorer.companion.eventlog.os.fsync", lambda fd: None)  # speed only
    path = tmp_path / "events.jsonl"
    log = EventLog(path)
    n = 3000
    for i in range(n):
        seq = i if i <= 1000 else i + 5  # a gap in the numbers, as a retired torn line leaves
        log.next_seq = seq
        log.append(rec(seq, t_s=10.0 + i, clip=f"/nonexistent/event_{seq:06d}.mp4", file_url=f"http://h/e{i}"))
        if i % 3 == 0:
            log.mark_clip(seq, "unavailable", "test")
    log.close()
    log = EventLog(path)  # nothing cached: every get() reads the file
    seqs = [r.seq for r in log.iter_records()]
    assert len(seqs) == n and seqs[1001] == 1006
    for s in [0, 1, 999, 1000, 1006, 2345, seqs[-1]] + list(range(1001, 1006)) + [seqs[-1] + 1, -1]:
        got = log.get(s)
        if s in (-1, seqs[-1] + 1) or 1001 <= s < 1006:
            assert got is None, s
        else:
            assert got is not None and got.seq == s and got.t_s == 10.0 + (s - 5 if s > 1000 else s)
            assert got.file_url == ""  # the clip is not on disk: the recovery answer says so
    assert len(log._recent) <= CACHE
    log.close()


def retained_bytes(obj: object) -> int:
    """Everything reachable from ``obj`` (not classes, modules or functions), by sys.getsizeof:
    what the object keeps alive, whatever other threads of the test process allocate."""
    seen: set[int] = set()
    stack, total = [obj], 0
    while stack:
        o = stack.pop()
        if id(o) in seen or isinstance(o, (type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType)):
            continue
        seen.add(id(o))
        total += sys.getsizeof(o)
        stack.extend(gc.get_referents(o))
    return total


def test_memory_does_not_grow_with_the_number_of_triggers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("dino_explorer.companion.eventlog.os.fsync", lambda fd: None)
    log = EventLog(tmp_path / "events.jsonl")
    for i in range(2 * CACHE):  # the cache fills first
        log.append(rec(i, clip=f"/c/event_{i:06d}.mp4"))
        log.mark_clip(i, "written")
    full_cache = retained_bytes(log)
    for i in range(2 * CACHE, 2 * CACHE + 5000):
        log.append(rec(i, clip=f"/c/event_{i:06d}.mp4"))
        log.mark_clip(i, "written")
    after = retained_bytes(log)
    one_record = retained_bytes(rec(0, clip="/c/event_000000.mp4"))
    # holding the 5000 records would add 5000 x one_record (~0.5 KB each): it stays the same
    assert after <= full_cache + 2 * one_record, (full_cache, after, one_record)
    assert log.get(10) == rec(10, clip="/c/event_000010.mp4")  # old ones still found, from the file
    log.close()


def test_clip_notes_and_the_recovery_answer(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "events.jsonl"
    clips = tmp_path / "clips"
    clips.mkdir()
    log = EventLog(path)
    for i in range(3):
        log.append(rec(i, clip=str(clips / f"event_{i:06d}.mp4"), file_url=f"http://h/event_{i:06d}.mp4"))
    assert log.get(0).file_url == "http://h/event_000000.mp4"  # pending: it is being written
    (clips / "event_000000.mp4").write_bytes(b"mp4")
    log.mark_clip(0, "written", "1 frame")
    log.mark_clip(1, "unavailable", "no frames")
    assert log.get(0).file_url.endswith("event_000000.mp4") and log.get(1).file_url == ""
    log._fh.close()  # kill -9: #2 was announced, its clip never written, no note
    (clips / "event_000000.mp4").unlink()  # and #0 went away (an operator, a full disk)
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.eventlog"):
        log = EventLog(path)
    assert any("1 announced clip(s) were never written" in r.getMessage() for r in caplog.records)
    notes = [(n.seq, n.state) for n in log.iter_notes()]
    # #0's file is gone without a note: the open records it as deleted (as if retention had)
    assert notes == [(0, "written"), (1, "unavailable"), (0, "deleted"), (2, "unavailable")]
    assert [log.get(i).file_url for i in range(3)] == ["", "", ""]
    log.close()


def test_one_writer_readers_read_only(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    w = EventLog(path, exclusive=True)
    w.append(rec(0, clip="/nowhere.mp4", file_url="http://h/x"))
    with pytest.raises(UserError, match="in use by another process"):
        EventLog(path, exclusive=True)
    r = EventLog(path)
    assert r.readonly and r.count == 1 and r.get(0).seq == 0
    assert list(r.iter_notes()) == []  # a reader repairs nothing
    with pytest.raises(UserError, match="read-only"):
        r.append(rec(1))
    r.close()
    w.close()
    with pytest.raises(UserError, match="is a directory"):
        EventLog(tmp_path)


def _encoded(n: int, fps: float = 10.0) -> tuple[list[EncodedFrame], bytes]:
    enc = H264Encoder(64, 48, fps, 300_000)
    rng = np.random.default_rng(1)
    frames = [f for i in range(n) for f in enc.encode(rng.integers(0, 255, (48, 64, 3), np.uint8), i, i / fps)]
    return frames, enc.extradata


def test_clips_are_fsynced_file_then_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real = os.fsync
    monkeypatch.setattr(
        "dino_explorer.companion.uplink.mp4.os.fsync",
        lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real(fd)),
    )
    frames, extra = _encoded(12)
    out = tmp_path / "event_000000.mp4"
    write_mp4(out, frames[:11], extra, 64, 48, 10.0)
    assert synced == [str(out) + ".part", str(tmp_path)]


def test_clip_writer_reports_every_clip_state(tmp_path: Path) -> None:
    states: list[tuple[int, str]] = []
    w = ClipWriter(
        tmp_path / "clips",
        64,
        48,
        10.0,
        0.3,
        max_count=2,
        max_bytes=10**9,
        make_encoder=lambda: H264Encoder(64, 48, 10.0, 300_000),
        on_state=lambda seq, state, detail: states.append((seq, state)),
    )
    ring = FrameRing(capacity_s=60.0, max_bytes=10**9)
    rng = np.random.default_rng(1)
    for i in range(40):
        ring.add(i, i / 10, rng.integers(0, 255, (48, 64, 3), np.uint8))
    # before the ring: no frames, so no clip to announce (None: the record carries no URL)
    assert w.schedule(0, -50.0, ring, last_index=39) is None
    for seq, t in ((1, 1.0), (2, 2.0), (3, 3.0)):
        assert w.schedule(seq, t, ring, last_index=39) == tmp_path / "clips" / f"event_{seq:06d}.mp4"
    w.poll(3.9, H264Encoder(64, 48, 10.0, 300_000).extradata, final=True)
    assert states == [(1, "written"), (2, "written"), (3, "written"), (1, "deleted")]
    assert sorted(p.name for p in (tmp_path / "clips").iterdir()) == ["event_000002.mp4", "event_000003.mp4"]


def test_a_log_without_write_permission_is_read_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "events.jsonl"
    w = EventLog(path)
    w.append(rec(0))
    w.close()
    real_open = open

    def no_write(file, mode="r", *a, **kw):  # as for a tool reading the daemon's log (root ignores modes)
        if "a" in mode or "w" in mode:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, mode, *a, **kw)

    monkeypatch.setattr("dino_explorer.companion.eventlog.open", no_write, raising=False)
    r = EventLog(path)
    assert r.readonly and r.get(0) == rec(0) and r.count == 1
    r.close()
    with pytest.raises(UserError, match="cannot be opened for append"):
        EventLog(path, exclusive=True)
    with pytest.raises(UserError, match="cannot be opened for append"):
        EventLog(tmp_path / "new.jsonl")  # nothing to read either


def test_a_with_block_releases_the_writer_lock(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    with EventLog(path, exclusive=True) as w:
        w.append(rec(0))
        with pytest.raises(UserError, match="in use by another process"):
            EventLog(path, exclusive=True)
    with EventLog(path, exclusive=True) as again:  # the lock went with the block
        assert not again.readonly and again.count == 1
