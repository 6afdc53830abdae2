"""Reading recorded video (PyAV) and selecting frames at the analysis rate."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from dino_explorer.companion.errors import UserError

log = logging.getLogger(__name__)


class RateGate:
    """Accept timestamps at (at most) ``rate_hz``: the first frame at or after each ``k / rate``.

    Pure bookkeeping shared by replay and the daemon, so both pick the same analysis frames.
    """

    def __init__(self, rate_hz: float, t0: float = 0.0) -> None:
        if rate_hz <= 0:
            raise ValueError(f"analysis rate must be > 0, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self.t0 = t0
        self.k = 0  # index of the next due slot

    def accept(self, t_s: float) -> bool:
        due = self.t0 + self.k * self.period
        if t_s + 1e-6 < due:
            return False
        # skip slots already past (a slow source must not produce a burst)
        self.k = int(math.floor((t_s - self.t0) / self.period + 1e-6)) + 1
        return True


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    n_frames: int  # 0 when the container does not say
    duration_s: float


def probe(path: Path | str) -> VideoInfo:
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        fps = float(stream.average_rate or stream.guessed_rate or 0.0)
        duration = (
            float(stream.duration * stream.time_base)
            if stream.duration and stream.time_base
            else (container.duration / 1e6 if container.duration else 0.0)
        )
        return VideoInfo(
            path, stream.codec_context.width, stream.codec_context.height, fps, int(stream.frames or 0), duration
        )
    finally:
        container.close()


def _open(path: Path) -> av.container.InputContainer:
    if not path.is_file():
        raise UserError(f"video {path}: no such file")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as exc:
        raise UserError(f"video {path}: cannot be opened as a video ({exc})") from None
    if not container.streams.video:
        container.close()
        raise UserError(f"video {path}: has no video stream")
    return container


# AVColorSpace values that mean BT.601 (or nothing said, which swscale also reads as BT.601) and
# AVColorRange values of limited ("MPEG", 16-235) range or nothing said
_BT601 = frozenset({2, 5, 6})  # UNSPECIFIED, BT470BG, SMPTE170M
_LIMITED = frozenset({0, 1})  # UNSPECIFIED, MPEG


def frame_rgb(frame: av.VideoFrame) -> np.ndarray:
    """The RGB uint8 ``(H, W, 3)`` of a decoded frame, the same on every architecture.

    The common case, 4:2:0 planar BT.601 limited range of even size (H.264 from a camera or a
    file), goes through OpenCV's fixed-point BT.601 conversion (chroma nearest, Y clamped at 16):
    integer arithmetic whose SIMD paths give the scalar code's bits. swscale's own yuv420p ->
    rgb24 has per-architecture SIMD paths that do not: on the NOAA clip x86_64 and aarch64 gave
    different values for 68 % of the channels, by up to 2 (docs/blueos.md, "arm64"). Other
    formats, ranges and colour spaces are left to swscale."""
    if (
        frame.format.name == "yuv420p"
        and frame.width % 2 == 0
        and frame.height % 2 == 0
        and frame.colorspace in _BT601
        and frame.color_range in _LIMITED
    ):
        rgb: np.ndarray = cv2.cvtColor(frame.to_ndarray(), cv2.COLOR_YUV2RGB_I420)
        return rgb
    out: np.ndarray = frame.to_ndarray(format="rgb24")
    return out


def iter_frames(path: Path | str) -> Iterator[tuple[int, float, np.ndarray]]:
    """Yield ``(frame_index, t_s, rgb uint8)`` for every decoded frame (:func:`frame_rgb`)."""
    for i, t, frame in _decode(Path(path)):
        yield i, t, frame_rgb(frame)


def _decode(path: Path) -> Iterator[tuple[int, float, av.VideoFrame]]:
    """``(frame_index, t_s from the first frame, decoded frame)``; RGB conversion is the caller's.

    A truncated or damaged file gives what decodes, with a warning that compares it with what
    the container promised (its frame count or duration); an error before any frame is a
    :class:`UserError`."""
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        fps = float(stream.average_rate or 30.0)
        expected = int(stream.frames or 0)
        duration = (
            float(stream.duration * stream.time_base)
            if stream.duration and stream.time_base
            else (container.duration / 1e6 if container.duration else 0.0)
        )
        t_first: float | None = None
        i, t_last, error = -1, 0.0, ""
        try:
            for i, frame in enumerate(container.decode(stream)):
                t = float(frame.time) if frame.time is not None else i / fps
                t_first = t if t_first is None else t_first
                t_last = t - t_first
                yield i, t_last, frame
        except av.FFmpegError as exc:
            if i < 0:
                raise UserError(f"video {path}: no frame could be decoded ({exc})") from None
            error = f"; decoding stopped: {exc}"
        _warn_short(path, i + 1, t_last + 1.0 / fps, expected, duration, error)
    finally:
        container.close()


def _warn_short(path: Path, decoded: int, span_s: float, expected: int, duration_s: float, error: str) -> None:
    """Say so when fewer frames decoded than the container lists (or its duration implies)."""
    short_count = expected > 0 and decoded < expected
    short_time = expected == 0 and duration_s > 0 and span_s < 0.98 * duration_s
    if short_count or short_time or error:
        promised = f"{expected} frames" if expected else f"{duration_s:.2f} s"
        log.warning(
            "video %s: only %d frames (%.2f s) decoded of the %s the container lists%s -- truncated "
            "or damaged; using what decoded",
            path,
            decoded,
            span_s,
            promised,
            error,
        )


def iter_analysis_frames(path: Path | str, rate_hz: float) -> Iterator[tuple[int, float, np.ndarray]]:
    """Frames of ``path`` selected at the analysis rate by :class:`RateGate` (only those are
    converted to RGB: a 30 FPS file at 10 Hz skips two conversions in three)."""
    gate = RateGate(rate_hz)
    for i, t, frame in _decode(Path(path)):
        if gate.accept(t):
            yield i, t, frame_rgb(frame)


def frame_pts(path: Path | str) -> tuple[list[int], tuple[int, int]]:
    """Presentation timestamps of every frame of the video stream, in presentation order, and
    the stream's time base ``(numerator, denominator)``, from the demuxer alone (no decoding):
    position ``i`` is the frame :func:`iter_frames` numbers ``i``. A :class:`UserError` when a
    packet has no timestamp or two share one (such a file can only be read from its start)."""
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        tb = stream.time_base
        pts = [p.pts for p in container.demux(stream) if p.size > 0]
    finally:
        container.close()
    if tb is None:
        raise UserError(f"video {path}: the video stream has no time base; cannot seek in it")
    if any(p is None for p in pts):
        raise UserError(f"video {path}: a packet without a timestamp; cannot seek in it")
    ordered = sorted(int(p) for p in pts if p is not None)
    if len(set(ordered)) != len(ordered):
        raise UserError(f"video {path}: two frames share a timestamp; cannot seek in it")
    if not ordered:
        raise UserError(f"video {path}: no frame in the container")
    return ordered, (tb.numerator, tb.denominator)


def iter_analysis_frames_from(
    path: Path | str, rate_hz: float, pts: list[int], start: int, stop: int | None = None
) -> Iterator[tuple[int, float, np.ndarray]]:
    """:func:`iter_analysis_frames` from frame ``start`` (one that pass selects) to before frame
    ``stop``, with the same frame indices and times: the demuxer seeks to the keyframe at or
    before ``start`` and the frames before it are decoded and dropped. ``pts`` is
    :func:`frame_pts` of this file; a decoded frame whose timestamp it lacks is a
    :class:`UserError` (the file is not what was indexed)."""
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        tb = stream.time_base
        if tb is None or not 0 <= start < len(pts):
            raise UserError(f"video {path}: cannot start at frame {start} of {len(pts)}")
        index = {p: i for i, p in enumerate(pts)}
        t_first = float(pts[0]) * tb.numerator / tb.denominator  # as PyAV's Frame.time computes it
        # a fresh gate accepts ``start`` (a frame the whole pass accepts) and then sets its next
        # slot from that frame's time alone, as the whole pass's gate does there
        gate = RateGate(rate_hz)
        container.seek(pts[start], stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            i = index.get(frame.pts) if frame.pts is not None else None
            if i is None:
                raise UserError(f"video {path}: decoded a frame (pts {frame.pts}) the index lacks")
            if i < start:
                continue
            if gate.k == 0 and i != start:  # the demuxer sought past the wanted frame
                raise UserError(f"video {path}: seeking to frame {start} landed on frame {i}")
            if stop is not None and i >= stop:
                break
            t = float(frame.time) - t_first
            if gate.accept(t):
                yield i, t, frame_rgb(frame)
    finally:
        container.close()


def analysis_samples(pts: list[int], time_base_s: tuple[int, int], rate_hz: float) -> list[tuple[int, float]]:
    """``(frame_index, t_s)`` of every frame :func:`iter_analysis_frames` selects, from
    :func:`frame_pts` and the stream's time base ``(numerator, denominator)``, without decoding."""
    num, den = time_base_s
    t_first = float(pts[0]) * num / den
    gate = RateGate(rate_hz)
    out = []
    for i, p in enumerate(pts):
        t = float(p) * num / den - t_first
        if gate.accept(t):
            out.append((i, t))
    return out
