"""A full disk, for real: the clip directory and the event log on a small tmpfs that this test
mounts (root only; skipped otherwise). Clips are evicted oldest first within max_bytes and when
the disk fills; a clip that cannot be written is not announced as available (no URL); the event
log keeps every record (its reserve) and never tears a line; all of it recovers when space returns."""

from __future__ import annotations

import errno
import os
import subprocess
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion.eventlog import RESERVE_BYTES, EventLog, EventRecord
from dino_explorer.companion.uplink.clips import ClipWriter, clip_seq
from dino_explorer.companion.uplink.h264 import H264Encoder
from dino_explorer.companion.uplink.ring import FrameRing

FPS = 10.0
W, H = 160, 120


@pytest.fixture
def small_fs(tmp_path: Path):
    mnt = tmp_path / "fs"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _enc() -> H264Encoder:
    return H264Encoder(W, H, FPS, 1_000_000)


def _fill(path: Path) -> int:
    """Write ``path`` until the file system is full; returns its size."""
    chunk = os.urandom(64 * 1024)
    n = 0
    with open(path, "wb", buffering=0) as f:
        while True:
            try:
                n += f.write(chunk[: max(1, len(chunk))])
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
                chunk = chunk[: len(chunk) // 2]
                if not chunk:
                    return n


class Vehicle:
    """The daemon's trigger path in small: clip scheduled, event logged, clip finished."""

    def __init__(self, root: Path, max_bytes: int) -> None:
        self.events = EventLog(root / "events.jsonl", exclusive=True)
        self.clips = ClipWriter(root / "clips", W, H, FPS, 1.0, 1000, max_bytes, _enc, self.events.mark_clip)
        self.ring = FrameRing(30.0, 10**9)
        self.rng = np.random.default_rng(0)
        self.index, self.t = 0, 0.0

    def trigger(self) -> EventRecord:
        for _ in range(25):  # 2.5 s of noise (large frames) into the ring
            self.ring.add(self.index, self.t, self.rng.integers(0, 255, (H, W, 3), np.uint8))
            self.index, self.t = self.index + 1, self.t + 1 / FPS
        seq = self.events.next_seq
        path = self.clips.schedule(seq, self.t - 1.2, self.ring, self.index - 1)
        rec = EventRecord(
            seq,
            self.t - 1.2,
            0,
            0,
            1.0,
            1.0,
            0.5,
            seq,
            self.t,
            clip=str(path or ""),
            file_url=f"http://x/{path.name}" if path else "",
        )
        self.events.append(rec)  # the announcement carries what rec carries
        self.clips.work(100)
        self.clips.poll(self.t + 5, _enc().extradata, final=True)
        return rec


def _clip_bytes(d: Path) -> int:
    return sum(p.stat().st_size for p in d.glob("event_*.mp4"))


def test_a_full_disk_evicts_clips_keeps_the_log_and_recovers(small_fs: Path) -> None:
    root = small_fs / "state"
    v = Vehicle(root, max_bytes=2_000_000)
    clips = root / "clips"
    assert (root / "events.jsonl.reserve").stat().st_size == RESERVE_BYTES
    recs = [v.trigger() for _ in range(12)]
    per_clip = _clip_bytes(clips) / len(list(clips.glob("event_*.mp4")))
    assert per_clip > 100_000  # large enough that 12 of them exceed max_bytes
    # 1. retention within max_bytes, oldest first
    left = sorted(clip_seq(p) for p in clips.glob("event_*.mp4"))
    assert _clip_bytes(clips) <= 2_000_000 and left == list(range(12 - len(left), 12)) and len(left) < 12
    # 2. the disk fills (someone else's file): the next clips evict the oldest to make room
    filler = small_fs / "filler"
    _fill(filler)
    before = set(left)
    rec = v.trigger()
    assert rec.file_url and Path(rec.clip).is_file()
    after = {clip_seq(p) for p in clips.glob("event_*.mp4")}
    gone = sorted(before - after)
    assert gone and gone == sorted(before)[: len(gone)]  # oldest first
    # 3. nothing left to evict: the clip is not announced as available; the log keeps its records
    for p in clips.glob("event_*.mp4"):
        os.unlink(p)
    _fill(small_fs / "filler2")
    lost = [v.trigger() for _ in range(30)]
    assert all(r.file_url == "" and r.clip == "" for r in lost)
    assert v.events.reserve.used == 1 and not (root / "events.jsonl.reserve").exists()
    assert not list(clips.glob(".event_*.seg")) and not list(clips.glob("*.part"))
    # 4. space returns: clips again, the reserve is taken back
    filler.unlink()
    (small_fs / "filler2").unlink()
    back = v.trigger()
    assert back.file_url and Path(back.clip).is_file()
    with av.open(back.clip) as c:
        assert sum(1 for _ in c.decode(video=0)) > 10
    assert (root / "events.jsonl.reserve").stat().st_size == RESERVE_BYTES
    v.events.close()
    # every record is in the log, in order, none damaged; notes tell each clip's fate
    with EventLog(root / "events.jsonl") as log:
        logged = [r.seq for r in log.iter_records()]
        assert logged == [r.seq for r in [*recs, rec, *lost, back]] and log.damaged == 0
        fates = {n.seq: n.state for n in log.iter_notes() if n.kind == "clip"}
    assert all(fates[s] == "deleted" for s in gone) and fates[back.seq] == "written"
    assert not any(r.seq in fates for r in lost)  # never announced with a clip: no clip fate


def test_an_event_line_that_hits_the_full_disk_is_never_torn(small_fs: Path) -> None:
    root = small_fs / "state"
    log = EventLog(root / "events.jsonl", exclusive=True)
    _fill(small_fs / "filler")
    big = {"note": 1.0}
    n = 0
    try:  # the reserve takes ~300 records of this size, then the disk is truly full
        while True:
            log.append(EventRecord(n, 0.0, 0, 0, 1.0, 1.0, 0.5, n, 0.0, extra={f"k{i}": 1.0 for i in range(60)} | big))
            n += 1
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    log.close()
    assert n > 100
    with EventLog(root / "events.jsonl") as reader:  # read-only view: no repairs
        assert [r.seq for r in reader.iter_records()] == list(range(n)) and reader.damaged == 0
    assert (root / "events.jsonl").read_bytes().endswith(b"\n")  # the failed line left nothing


def test_the_sdp_on_a_full_disk_keeps_the_last_one_and_the_daemon_runs_on(small_fs: Path) -> None:
    """The fault soak's find: ``write_sdp`` at start-up on a full disk was a traceback and exit 1."""
    from dino_explorer.companion.uplink.rtp import sdp_text, write_sdp

    sdp = small_fs / "state" / "uplink.sdp"
    assert write_sdp(sdp, "127.0.0.1", 5600)
    _fill(small_fs / "filler")
    assert write_sdp(sdp, "192.168.2.1", 5601) is False
    assert sdp.read_bytes() == sdp_text("127.0.0.1", 5600).encode() and not list(sdp.parent.glob("*.part"))


def test_a_clip_write_that_finds_the_disk_full_leaks_no_descriptor(small_fs: Path) -> None:
    """The fault soak's find: FFmpeg's failed close kept the .part's descriptor (11 deleted files
    held open after a few minutes of a filling disk)."""
    from dino_explorer.companion.uplink.mp4 import write_mp4

    enc = _enc()
    rng = np.random.default_rng(5)
    frames = [f for i in range(20) for f in enc.encode(rng.integers(0, 255, (H, W, 3), np.uint8), i, i / FPS)]
    _fill(small_fs / "filler")
    before = len(os.listdir("/proc/self/fd"))
    for k in range(5):
        with pytest.raises((OSError, av.FFmpegError)):
            write_mp4(small_fs / f"event_{k:06d}.mp4", frames, enc.extradata, W, H, FPS)
        (small_fs / f"event_{k:06d}.mp4.part").unlink(missing_ok=True)
    assert len(os.listdir("/proc/self/fd")) == before
