"""Event clips: ``[t* - w, t* + w]`` at the full camera rate, remuxed (not re-encoded) from
the ring of encoded frames into MP4 files in the clip directory, with count/byte retention.

A clip is scheduled when the trigger is confirmed and written once the ring holds frames past
``t* + w`` (or at shutdown with what there is). Files appear atomically (written under a
``.part`` name, fsynced, renamed, the directory fsynced), so the HTTP server never serves half
a clip and a clip that was announced as written survives a power cut. What became of each
clip (written / unavailable / deleted by retention) goes to ``on_state`` -- the event log.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av

from companion.uplink.h264 import EncodedFrame, remux_stream, to_av_packet
from companion.uplink.ring import EncodedRing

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


def no_clip_state(seq: int, state: str, detail: str) -> None:
    pass


class ClipWriter:
    def __init__(
        self,
        directory: Path,
        width: int,
        height: int,
        fps: float,
        window_s: float,
        max_count: int,
        max_bytes: int,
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
        self.pending: list[PendingClip] = []
        self.n_written = 0

    def path_for(self, seq: int) -> Path:
        return self.dir / clip_name(seq)

    def schedule(self, seq: int, t_star: float) -> Path:
        path = self.path_for(seq)
        self.pending.append(PendingClip(seq, t_star - self.window_s, t_star + self.window_s, path))
        return path

    def poll(self, ring: EncodedRing, extradata: bytes, final: bool = False) -> list[Path]:
        """Write the clips whose window the ring has passed (all of them when ``final``)."""
        done = []
        for clip in list(self.pending):
            if not final and ring.latest_t < clip.hi:
                continue
            self.pending.remove(clip)
            frames = ring.span(clip.lo, clip.hi)
            if not frames:
                log.warning("clip #%d: no frames in the ring for [%.2f, %.2f] s", clip.seq, clip.lo, clip.hi)
                self.on_state(clip.seq, "unavailable", "no frames in the ring for its window")
                continue
            try:
                n = write_mp4(clip.path, frames, extradata, self.width, self.height, self.fps)
            except (av.FFmpegError, OSError) as exc:
                log.error("clip #%d: cannot write %s (%s)", clip.seq, clip.path, exc)
                clip.path.with_name(clip.path.name + ".part").unlink(missing_ok=True)
                self.on_state(clip.seq, "unavailable", f"write failed: {exc}")
                continue
            log.info(
                "clip #%d: %s, %d frames [%.2f, %.2f] s", clip.seq, clip.path.name, n, frames[0].t_s, frames[-1].t_s
            )
            self.on_state(clip.seq, "written", f"{n} frames, {clip.path.stat().st_size} bytes")
            self.n_written += 1
            done.append(clip.path)
            for gone in enforce_retention(self.dir, self.max_count, self.max_bytes, keep=clip.path):
                seq = clip_seq(gone)
                if seq is not None:
                    self.on_state(seq, "deleted", "retention")
        return done
