"""Event clips: ``[t* - w, t* + w]`` at the full camera rate, MP4 files in the clip directory,
with count/byte retention.

A clip is scheduled when its trigger is confirmed. Its frames from then on are the live
encoder's (the video output encodes every frame a pending clip covers, the first one as an IDR);
the ones before were kept raw (:class:`~companion.uplink.ring.FrameRing`) and the clip encodes
them with an encoder of its own, a few per camera frame (:meth:`ClipWriter.work`), so that no
camera frame waits for a whole second of encoding. Both encoders have the same settings, hence
the same SPS/PPS, and each part starts at an IDR: the two parts remux into one stream that
decodes. The clip is written once the live part has passed ``t* + w`` and its past part is
encoded (or at shutdown with what there is). Files appear atomically (written under a
``.part`` name, fsynced, renamed, the directory fsynced), so the HTTP server never serves half
a clip and a clip that was announced as written survives a power cut. What became of each
clip (written / unavailable / deleted by retention) goes to ``on_state`` -- the event log.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av

from companion.uplink.h264 import EncodedFrame, H264Encoder, remux_stream, to_av_packet
from companion.uplink.policy import EPS
from companion.uplink.ring import FrameRing, RawFrame

log = logging.getLogger(__name__)


def clip_name(seq: int) -> str:
    return f"event_{seq:06d}.mp4"


def write_mp4(path: Path, frames: list[EncodedFrame], extradata: bytes, width: int, height: int, fps: float) -> int:
    """Remux ``frames`` into ``path`` (timestamps start at 0); returns the frames written."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    out = av.open(str(tmp), "w", format="mp4")
    try:
        st = remux_stream(out, extradata, width, height)
        st.codec_context.framerate = Fraction(fps).limit_denominator(1001)
        base = frames[0].packets[0].dts if frames and frames[0].packets else 0
        n = 0
        for f in frames:
            for p in f.packets:
                out.mux(to_av_packet(p, st, base))
            n += 1
    finally:
        out.close()
    fsync_path(tmp)
    os.replace(tmp, path)
    fsync_path(path.parent)
    return n


def fsync_path(path: Path) -> None:
    """fsync a file or a directory (a rename is durable once its directory is)."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
    head: list[EncodedFrame]  # the past part, encoded
    tail: list[EncodedFrame]  # the live encoder's frames in [lo, hi] after ``after_index``

    def covers(self, index: int, t_s: float) -> bool:
        return index > self.after_index and self.lo - EPS <= t_s <= self.hi + EPS

    def encode_past(self, budget: int) -> int:
        """Encode up to ``budget`` of the past frames still to encode; returns how many it did."""
        n = min(budget, len(self.past))
        for _ in range(n):
            f = self.past.popleft()
            self.head.extend(self.encoder.encode(f.yuv, f.index, f.t_s))
        return n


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
        for stale in self.dir.glob("*.part"):
            stale.unlink(missing_ok=True)
        self.width, self.height, self.fps = width, height, fps
        self.window_s = window_s
        self.max_count, self.max_bytes = max_count, max_bytes
        self.make_encoder = make_encoder
        self.pending: list[PendingClip] = []
        self.n_written = 0

    def path_for(self, seq: int) -> Path:
        return self.dir / clip_name(seq)

    def schedule(self, seq: int, t_star: float, ring: FrameRing, last_index: int) -> Path:
        """A clip for the trigger at ``t_star``, confirmed after camera frame ``last_index``: its
        frames up to that one come from ``ring``, the later ones through :meth:`take`."""
        lo, hi = t_star - self.window_s, t_star + self.window_s
        past = deque(f for f in ring.span(lo - EPS, hi + EPS) if f.index <= last_index)
        path = self.path_for(seq)
        self.pending.append(PendingClip(seq, lo, hi, path, last_index, past, self.make_encoder(), [], []))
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
        """Write the clips whose window the live encoder has passed and whose past part is
        encoded (all of them when ``final``, encoding what is left)."""
        done = []
        for clip in list(self.pending):
            if not final and (clip.past or latest_t + EPS < clip.hi):
                continue
            self.pending.remove(clip)
            clip.encode_past(len(clip.past))
            clip.head.extend(clip.encoder.flush())
            path = self._write(clip, clip.head + clip.tail, extradata)
            if path is not None:
                done.append(path)
        return done

    def _write(self, clip: PendingClip, frames: list[EncodedFrame], extradata: bytes) -> Path | None:
        if not frames:
            log.warning("clip #%d: no frames held for [%.2f, %.2f] s", clip.seq, clip.lo, clip.hi)
            self.on_state(clip.seq, "unavailable", "no frames held for its window")
            return None
        try:
            n = write_mp4(clip.path, frames, extradata, self.width, self.height, self.fps)
        except (av.FFmpegError, OSError) as exc:
            log.error("clip #%d: cannot write %s (%s)", clip.seq, clip.path, exc)
            clip.path.with_name(clip.path.name + ".part").unlink(missing_ok=True)
            self.on_state(clip.seq, "unavailable", f"write failed: {exc}")
            return None
        log.info("clip #%d: %s, %d frames [%.2f, %.2f] s", clip.seq, clip.path.name, n, frames[0].t_s, frames[-1].t_s)
        self.on_state(clip.seq, "written", f"{n} frames, {clip.path.stat().st_size} bytes")
        self.n_written += 1
        for gone in enforce_retention(self.dir, self.max_count, self.max_bytes, keep=clip.path):
            seq = clip_seq(gone)
            if seq is not None:
                self.on_state(seq, "deleted", "retention")
        return clip.path
