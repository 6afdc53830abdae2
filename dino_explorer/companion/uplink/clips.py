"""Event clips: ``[t* - w, t* + w]`` at the full camera rate, MP4 files in the clip directory,
with count/byte retention.

A clip is scheduled when its trigger is confirmed. Its frames from then on are the live
encoder's (the video output encodes every frame a pending clip covers, the first one as an IDR);
the ones before were kept raw (:class:`~dino_explorer.companion.uplink.ring.FrameRing`) and the clip encodes
them with an encoder of its own, a few per camera frame (:meth:`ClipWriter.work`), so that no
camera frame waits for a whole second of encoding. Both encoders have the same settings, hence
the same SPS/PPS, and each part starts at an IDR: the two parts remux into one stream that
decodes.

Nothing announced is lost (:mod:`dino_explorer.companion.uplink.segments`): when the trigger is confirmed the
seconds before ``t*`` are encoded at once and written as the clip's first durable segment
before :meth:`ClipWriter.schedule` returns the path that the announcement carries (a clip whose
first segment cannot be written is not announced: ``schedule`` returns None); the later frames
follow as segments at least every :data:`~dino_explorer.companion.uplink.segments.SEGMENT_S` seconds. After
a crash the restart finishes the clip from its segments. The clip is written once the live part
has passed ``t* + w`` and its past part is encoded (or at shutdown with what there is). Files
appear atomically (:func:`~dino_explorer.companion.uplink.mp4.write_mp4`), so the HTTP server never serves
half a clip. A full disk evicts finished clips oldest first to make room. What became of each
clip (written / unavailable / deleted) goes to ``on_state`` -- the event log.
"""

from __future__ import annotations

import errno
import logging
import shutil
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import av

from dino_explorer.companion.eventlog import RESERVE_BYTES as KEEP_FREE  # never taken from the event log
from dino_explorer.companion.uplink.h264 import EncodedFrame, H264Encoder
from dino_explorer.companion.uplink.mp4 import fsync_path, write_mp4
from dino_explorer.companion.uplink.policy import EPS
from dino_explorer.companion.uplink.ring import FrameRing, RawFrame
from dino_explorer.companion.uplink.segments import SEGMENT_S, Segments, finish_interrupted, is_no_space

log = logging.getLogger(__name__)

__all__ = ["ClipWriter", "PendingClip", "clip_name", "clip_seq", "enforce_retention", "fsync_path", "write_mp4"]


def clip_name(seq: int) -> str:
    return f"event_{seq:06d}.mp4"


def clip_seq(path: Path) -> int | None:
    """The event number in a clip's file name (``event_000042.mp4`` -> 42)."""
    stem = path.name.removeprefix("event_").removesuffix(".mp4")
    return int(stem) if stem.isdigit() else None


def enforce_retention(directory: Path, max_count: int, max_bytes: int, keep: Path | None = None) -> list[Path]:
    """Delete the oldest clips beyond ``max_count`` files or ``max_bytes``; returns those deleted."""
    clips = sorted(directory.glob("event_*.mp4"))
    sizes = {p: p.stat().st_size for p in clips}
    total = sum(sizes.values())
    deleted: list[Path] = []
    for p in clips:
        if len(clips) - len(deleted) <= max_count and total <= max_bytes:
            break
        if p == keep:
            continue
        p.unlink(missing_ok=True)
        total -= sizes[p]
        deleted.append(p)
    for p in deleted:
        log.info("clip retention: deleted %s", p.name)
    return deleted


@dataclass
class PendingClip:
    seq: int
    lo: float
    hi: float
    path: Path
    after_index: int  # frames with a larger index come from the live encoder (its part)
    past: deque[RawFrame]  # frames from before the trigger was confirmed, still to encode
    encoder: H264Encoder  # the past part's own encoder: its first frame is an IDR
    segments: Segments  # what is durable so far
    head: list[EncodedFrame] = field(default_factory=list)  # the past part, encoded
    tail: list[EncodedFrame] = field(default_factory=list)  # the live encoder's frames in [lo, hi]
    head_done: bool = False  # the past part is encoded and its encoder flushed
    seg_t: float = 0.0  # camera time of the last segment written
    stuck: bool = False  # its final write found the disk full
    retry_t: float = -float("inf")  # then: tried again from this camera time

    def covers(self, index: int, t_s: float) -> bool:
        return index > self.after_index and self.lo - EPS <= t_s <= self.hi + EPS

    def encode_past(self, budget: int) -> int:
        """Encode up to ``budget`` of the past frames still to encode; returns how many it did."""
        n = min(budget, len(self.past))
        for _ in range(n):
            f = self.past.popleft()
            self.head.extend(self.encoder.encode(f.yuv, f.index, f.t_s))
        if not self.past and not self.head_done:
            self.head.extend(self.encoder.flush())
            self.head_done = True
        return n

    def ordered(self) -> list[EncodedFrame]:
        """The clip's frames in order so far (the live part only once the past part is done)."""
        return self.head + self.tail if self.head_done else self.head


def no_clip_state(seq: int, state: str, detail: str) -> None:
    pass


class ClipWriter:
    """``make_encoder()`` builds an encoder with the live encoder's settings (one per clip)."""

    def __init__(
        self,
        directory: Path,
        width: int,
        height: int,
        fps: float,
        window_s: float,
        max_count: int,
        max_bytes: int,
        make_encoder: Callable[[], H264Encoder],
        on_state: Callable[[int, str, str], None] = no_clip_state,
    ) -> None:
        self.dir = Path(directory).resolve()  # absolute paths in the event log: any cwd finds them
        self.on_state = on_state
        self.dir.mkdir(parents=True, exist_ok=True)
        finish_interrupted(self.dir)  # (the daemon does this before its event log settles)
        for stale in self.dir.glob("*.part"):
            stale.unlink(missing_ok=True)
        self.width, self.height, self.fps = width, height, fps
        self.window_s = window_s
        self.max_count, self.max_bytes = max_count, max_bytes
        self.make_encoder = make_encoder
        self.pending: list[PendingClip] = []
        self.n_written = 0
        self.segment_failures = 0

    def path_for(self, seq: int) -> Path:
        return self.dir / clip_name(seq)

    def schedule(self, seq: int, t_star: float, ring: FrameRing, last_index: int) -> Path | None:
        """A clip for the trigger at ``t_star``, confirmed after camera frame ``last_index``: its
        frames up to that one come from ``ring``, the later ones through :meth:`take`. The
        seconds before ``t_star`` are encoded and durable when this returns the clip's path;
        None (no clip to announce) when the ring holds none of them or they cannot be written."""
        lo, hi = t_star - self.window_s, t_star + self.window_s
        past = [f for f in ring.span(lo - EPS, hi + EPS) if f.index <= last_index]
        pre = [f for f in past if f.t_s <= t_star + EPS]
        path = self.path_for(seq)
        if not pre:
            log.warning("clip #%d: the ring holds no frame of [%.2f, %.2f] s: no clip", seq, lo, t_star)
            return None
        path.unlink(missing_ok=True)  # a crash's orphan (finished from segments, never logged)
        enc = self.make_encoder()
        clip = PendingClip(seq, lo, hi, path, last_index, deque(past), enc,
                           Segments(path, enc.extradata, self.width, self.height, self.fps), seg_t=t_star)  # fmt: skip
        clip.encode_past(len(pre))  # the seconds before t*, now: durable before the announcement
        try:
            # room for the whole clip (about twice its first part) and its segments at once, beyond
            # what the event log keeps for itself: a clip announced must be finished
            need = 4 * sum(len(p.data) for f in clip.head for p in f.packets) + KEEP_FREE
            self._make_room(need, keep=path)
            self._with_room(lambda: clip.segments.append(clip.ordered()), keep=path)
        except OSError as exc:
            log.error("clip #%d: its first %d frames cannot be written (%s): announced without a clip",
                      seq, len(pre), exc.strerror or exc)  # fmt: skip
            clip.segments.remove()
            return None
        self.pending.append(clip)
        return path

    def wants(self, index: int, t_s: float) -> bool:
        """Whether a pending clip needs this frame from the live encoder."""
        return any(c.covers(index, t_s) for c in self.pending)

    def starts(self, index: int, t_s: float) -> bool:
        """Whether this frame begins a clip's live part (it must then be an IDR)."""
        return any(c.covers(index, t_s) and not c.tail for c in self.pending)

    def take(self, frame: EncodedFrame) -> None:
        for c in self.pending:
            if c.covers(frame.index, frame.t_s):
                c.tail.append(frame)

    def work(self, budget: int) -> int:
        """Encode up to ``budget`` past frames (oldest clip first); returns how many it did."""
        done = 0
        for c in self.pending:
            done += c.encode_past(budget - done)
        return done

    def poll(self, latest_t: float, extradata: bytes, final: bool = False) -> list[Path]:
        """Make the frames of pending clips durable every :data:`SEGMENT_S`; write the clips whose
        window the live encoder has passed and whose past part is encoded (all of them when
        ``final``, encoding what is left)."""
        done = []
        for clip in list(self.pending):
            if not final and (clip.past or latest_t + EPS < clip.hi or latest_t < clip.retry_t):
                if latest_t - clip.seg_t >= SEGMENT_S - EPS:
                    self._append_segment(clip, latest_t)
                continue
            self.pending.remove(clip)
            clip.encode_past(len(clip.past))
            path = self._write(clip, clip.ordered(), extradata)
            if path is not None:
                done.append(path)
            elif clip.stuck and not final:  # the disk filled meanwhile: again in a while
                clip.retry_t = latest_t + SEGMENT_S
                self.pending.append(clip)
        return done

    def _append_segment(self, clip: PendingClip, now_t: float) -> None:
        new = clip.ordered()[clip.segments.frames :]
        clip.seg_t = now_t
        if not new:
            return
        try:
            self._with_room(lambda: clip.segments.append(new), keep=clip.path)
        except OSError as exc:  # kept in memory: the next segment or the clip tries again
            self.segment_failures += 1
            if self.segment_failures == 1 or self.segment_failures % 100 == 0:
                log.warning("clip #%d: a segment of %d frames cannot be written (%s); %d failures so far",
                            clip.seq, len(new), exc.strerror or exc, self.segment_failures)  # fmt: skip

    def _make_room(self, need: int, keep: Path) -> None:
        """Evict finished clips oldest first until ``need`` bytes are free; OSError(ENOSPC) when
        they cannot be."""
        while shutil.disk_usage(self.dir).free < need:
            if not self._evict_oldest(keep):
                raise OSError(errno.ENOSPC, f"{need} bytes needed, {shutil.disk_usage(self.dir).free} free")

    def _evict_oldest(self, keep: Path) -> bool:
        busy = {c.path for c in self.pending} | {keep}
        victims = [p for p in sorted(self.dir.glob("event_*.mp4")) if p not in busy]
        if not victims:
            return False
        victims[0].unlink(missing_ok=True)
        log.warning("clips: disk full: deleted the oldest clip %s to make room", victims[0].name)
        seq = clip_seq(victims[0])
        if seq is not None:
            self.on_state(seq, "deleted", "disk full")
        return True

    def _with_room(self, write: Callable[[], object], keep: Path) -> None:
        """``write()``; on a full disk, delete finished clips oldest first and try again."""
        while True:
            try:
                write()
                return
            except (OSError, av.FFmpegError) as exc:
                if not is_no_space(exc) or not self._evict_oldest(keep):
                    raise

    def _write(self, clip: PendingClip, frames: list[EncodedFrame], extradata: bytes) -> Path | None:
        if not frames:
            log.warning("clip #%d: no frames held for [%.2f, %.2f] s", clip.seq, clip.lo, clip.hi)
            clip.segments.remove()
            self.on_state(clip.seq, "unavailable", "no frames held for its window")
            return None
        try:
            n = 0

            def write() -> None:
                nonlocal n
                n = write_mp4(clip.path, frames, extradata, self.width, self.height, self.fps)

            self._with_room(write, keep=clip.path)
        except (av.FFmpegError, OSError) as exc:
            clip.path.with_name(clip.path.name + ".part").unlink(missing_ok=True)
            if is_no_space(exc) and clip.segments.count:
                # announced and partly durable: never given up for want of space. Tried again
                # every SEGMENT_S; at shutdown the segments stay for the restart to finish
                if not clip.stuck:
                    log.warning("clip #%d: the disk is full; its segments are kept, writing it is retried", clip.seq)
                clip.stuck = True
                return None
            log.error("clip #%d: cannot write %s (%s)", clip.seq, clip.path, exc)
            clip.segments.remove()
            self.on_state(clip.seq, "unavailable", f"write failed: {exc}")
            return None
        clip.segments.remove()  # after the clip's rename is durable
        log.info("clip #%d: %s, %d frames [%.2f, %.2f] s", clip.seq, clip.path.name, n, frames[0].t_s, frames[-1].t_s)
        self.on_state(clip.seq, "written", f"{n} frames, {clip.path.stat().st_size} bytes")
        self.n_written += 1
        for gone in enforce_retention(self.dir, self.max_count, self.max_bytes, keep=clip.path):
            seq = clip_seq(gone)
            if seq is not None:
                self.on_state(seq, "deleted", "retention")
        return clip.path
