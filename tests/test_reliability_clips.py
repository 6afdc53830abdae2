"""Clips that were announced are never lost: the seconds before the trigger are durable before
``schedule`` returns the path the announcement carries, later frames follow as segments, and a
crash's segments become a shorter clip that decodes (dino_explorer/companion/uplink/segments.py)."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np

from dino_explorer.companion.uplink.clips import ClipWriter
from dino_explorer.companion.uplink.h264 import H264Encoder
from dino_explorer.companion.uplink.ring import FrameRing
from dino_explorer.companion.uplink.segments import SEGMENT_S, finish_interrupted, segment_dir

FPS = 10.0


def _enc() -> H264Encoder:
    return H264Encoder(64, 48, FPS, 300_000)


def _decoded(path: Path) -> list[float]:
    with av.open(str(path)) as c:
        return [float(f.time) for f in c.decode(video=0)]


def test_pre_trigger_seconds_are_on_disk_when_schedule_returns_and_a_crash_keeps_them(tmp_path: Path) -> None:
    clips = tmp_path / "clips"
    w = ClipWriter(clips, 64, 48, FPS, window_s=2.0, max_count=10, max_bytes=10**9, make_encoder=_enc)
    ring = FrameRing(capacity_s=10.0, max_bytes=10**9)
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 255, (48, 64, 3), np.uint8) for _ in range(80)]
    live = _enc()
    for i in range(52):  # 0.0 .. 5.1 s
        ring.add(i, i / FPS, frames[i])
    path = w.schedule(7, t_star=5.0, ring=ring, last_index=51)  # window [3, 7]; confirmed at 5.1 s
    seg = segment_dir(path)
    # before anything else happens: 3.0..5.0 s = 21 frames durable in segment 0, the clip not yet there
    assert not path.exists() and sorted(p.name for p in seg.iterdir()) == ["0000.mp4"]
    assert len(_decoded(seg / "0000.mp4")) == 21
    for i in range(52, 66):  # the live part, 5.2 .. 6.5 s: segments follow every SEGMENT_S
        t = i / FPS
        if w.wants(i, t):
            for f in live.encode(frames[i], i, t, keyframe=w.starts(i, t)):
                w.take(f)
        w.work(4)
        w.poll(t, live.extradata)
    names = sorted(p.name for p in seg.iterdir())
    assert len(names) >= 2 and SEGMENT_S <= 1.0, names
    # kill -9 now: the writer is gone, only the disk is left. The restart finishes the clip
    del w
    done = finish_interrupted(clips)
    assert [p for p, _n in done] == [path] and not seg.exists()
    times = _decoded(path)
    # at least the frames up to the last segment's second: 3.0 .. >= 5.5 s; never past 6.5 s
    assert len(times) == done[0][1] and 21 + 1 + 4 <= len(times) <= 35, len(times)
    assert times == sorted(times) and abs(times[0]) < 1e-6


def test_clean_end_leaves_the_clip_and_no_segments(tmp_path: Path) -> None:
    clips = tmp_path / "clips"
    w = ClipWriter(clips, 64, 48, FPS, window_s=0.5, max_count=10, max_bytes=10**9, make_encoder=_enc)
    ring = FrameRing(capacity_s=10.0, max_bytes=10**9)
    rng = np.random.default_rng(4)
    for i in range(30):
        ring.add(i, i / FPS, rng.integers(0, 255, (48, 64, 3), np.uint8))
    path = w.schedule(0, 2.0, ring, last_index=29)  # [1.5, 2.5], all in the ring
    w.work(100)
    assert w.poll(2.9, _enc().extradata) == [path]
    assert sorted(p.name for p in clips.iterdir()) == [path.name] and len(_decoded(path)) == 11
    assert finish_interrupted(clips) == []  # nothing left to finish


def test_a_second_daemon_refused_the_log_never_finishes_the_first_ones_clips(tmp_path: Path) -> None:
    import pytest

    from dino_explorer.companion.errors import UserError
    from dino_explorer.companion.eventlog import EventLog

    called: list[str] = []
    with EventLog(tmp_path / "events.jsonl", exclusive=True, recover=lambda: called.append("first")):
        with pytest.raises(UserError, match="in use by another process"):
            EventLog(tmp_path / "events.jsonl", exclusive=True, recover=lambda: called.append("second"))
        EventLog(tmp_path / "events.jsonl", recover=lambda: called.append("reader")).close()  # read-only view
    assert called == ["first"]
