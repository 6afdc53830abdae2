"""Ring buffer of encoded frames: every camera frame, H.264 at the full rate, last N seconds.

:class:`H264Encoder` is a standalone PyAV encoder (global header, so the SPS/PPS are also in
``extradata`` for MP4 clips; keyframe every second). :class:`EncodedRing` keeps the packets of
the last ``capacity_s`` seconds and hands out the span ``[lo, hi]`` starting at the keyframe at
or before ``lo`` so a clip cut from it decodes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from fractions import Fraction

import av
import numpy as np

from companion.uplink.rtp import CLOCK_HZ, encoder_options, h264_codec, to_video_frame


@dataclass(frozen=True)
class EncodedPacket:
    pts: int
    dts: int
    keyframe: bool
    data: bytes


@dataclass(frozen=True)
class EncodedFrame:
    index: int
    t_s: float
    packets: tuple[EncodedPacket, ...]

    @property
    def keyframe(self) -> bool:
        return any(p.keyframe for p in self.packets)


class H264Encoder:
    def __init__(self, width: int, height: int, fps: float, bitrate: int, codec: str = "libx264") -> None:
        cc = av.CodecContext.create(h264_codec(codec), "w")
        cc.width, cc.height, cc.pix_fmt = width, height, "yuv420p"
        cc.time_base = Fraction(1, CLOCK_HZ)
        cc.framerate = Fraction(fps).limit_denominator(1001)
        cc.gop_size = max(1, int(round(fps)))
        cc.max_b_frames = 0
        cc.bit_rate = bitrate
        cc.options = encoder_options(codec, fps)
        cc.flags |= av.codec.context.Flags.global_header
        cc.open()
        self.cc = cc
        self.width, self.height, self.fps = width, height, fps
        self._last_pts = -1

    @property
    def extradata(self) -> bytes:
        return bytes(self.cc.extradata or b"")

    def encode(self, frame_rgb: np.ndarray, t_s: float) -> tuple[EncodedPacket, ...]:
        pts = max(int(round(t_s * CLOCK_HZ)), self._last_pts + 1)
        self._last_pts = pts
        frame = to_video_frame(frame_rgb, self.width, self.height, pts)
        return tuple(_packet(p) for p in self.cc.encode(frame))


def _packet(p: av.Packet) -> EncodedPacket:
    if p.pts is None or p.dts is None:  # an encoder's packets are stamped; a clip needs both
        raise RuntimeError("H.264 encoder returned a packet without pts/dts")
    return EncodedPacket(p.pts, p.dts, bool(p.is_keyframe), bytes(p))


class EncodedRing:
    def __init__(self, capacity_s: float) -> None:
        self.capacity_s = capacity_s
        self._frames: deque[EncodedFrame] = deque()

    def add(self, frame: EncodedFrame) -> None:
        self._frames.append(frame)
        while self._frames and self._frames[0].t_s < frame.t_s - self.capacity_s:
            self._frames.popleft()

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def latest_t(self) -> float:
        return self._frames[-1].t_s if self._frames else -float("inf")

    def span(self, lo: float, hi: float) -> list[EncodedFrame]:
        """Frames with ``t <= hi`` from the last keyframe at or before ``lo`` (or the first
        keyframe after it when the ring does not reach back that far)."""
        frames = list(self._frames)
        start = None
        for i, f in enumerate(frames):
            if f.keyframe and (f.t_s <= lo or start is None):
                start = i
            if f.t_s > lo and start is not None:
                break
        if start is None:
            return []
        return [f for f in frames[start:] if f.t_s <= hi]
