"""The H.264 encoder of a camera stream (PyAV), and muxer streams for its packets.

:class:`H264Encoder` encodes the frames it is given, once each: the video output gives it the
frames that go up live or into a clip, and the live RTP uplink and those clips both take its
packets (a clip's frames from before its trigger go through an encoder of their own, with the
same settings). The uplink sends only some frames (the base rate, and every frame around a
trigger), so the stream's structure is chosen for that: no B-frames, no keyframe placed by the
encoder itself (libx264 ``keyint=infinite``, ``scenecut=0``), and an IDR frame exactly where the
caller asks for one (``keyframe=True``: a frame that starts a run of sent frames, so a receiver
never gets a frame whose reference it did not get, or a clip's live part) and at least every
:data:`KEYFRAME_INTERVAL_S` seconds (a receiver that joins late starts at one). An IDR empties
the decoder's reference list, so any subset of the encoded frames in which each run of
consecutive ones starts at an IDR decodes exactly as the whole stream does
(tests/test_uplink_single_encode.py checks that with ffmpeg on the received RTP).
SPS/PPS are in ``extradata`` (global header, for MP4 clips) and repeated in-band before every
IDR (for RTP receivers, whose SDP carries no parameter sets).
"""

from __future__ import annotations

import io
import typing
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from typing import Literal

import av
import cv2
import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.video import RateGate

CLOCK_HZ = 90_000  # RTP's video clock; also the time base of the encoder and the clips
KEYFRAME_INTERVAL_S = 1.0
MAX_WAITING = 256  # frames in the encoder at once (libx264 zerolatency: one; a hardware encoder: a few)
Codec = Literal["libx264", "h264_v4l2m2m"]  # literal names: PyAV then types the encoder as video
CODECS: tuple[Codec, ...] = typing.get_args(Codec)


def h264_codec(codec: str) -> Codec:
    """``codec`` as one of :data:`CODECS` that this FFmpeg build has, or a one-line error."""
    for name in CODECS:
        if codec == name:
            if name not in av.codecs_available:
                raise UserError(f"video codec {codec!r} is not available in this FFmpeg build")
            return name
    raise UserError(f"video codec {codec!r} is not supported; valid choices: {', '.join(CODECS)}")


def encoder_options(codec: str) -> dict[str, str]:
    if codec == "libx264":
        # forced-idr: a forced keyframe is an IDR (not an open-GOP I frame that later frames
        # may reach across); keyint=infinite + scenecut=0: x264 places no keyframe of its own
        return {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "forced-idr": "1",
            "x264-params": "repeat-headers=1:keyint=infinite:scenecut=0:bframes=0",
        }
    return {}  # h264_v4l2m2m: its gop_size is the fallback; forced keyframes are honoured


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


def to_i420(frame_rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """An RGB frame as the encoder's planar YUV 4:2:0 (I420: ``(height * 3 // 2, width)``),
    resized when its size differs. OpenCV's conversion (BT.601, limited range, as swscale's)
    is several times cheaper than PyAV's reformat (docs/performance.md, "Why the code is as it
    is"), and a frame kept in I420 is half the bytes of RGB."""
    rgb: np.ndarray = np.ascontiguousarray(frame_rgb, dtype=np.uint8)
    if rgb.shape[:2] != (height, width):
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)


def to_video_frame(frame: np.ndarray, width: int, height: int, pts: int) -> av.VideoFrame:
    """``frame`` (I420 at this size, or RGB of any size) as a stamped yuv420p frame."""
    yuv = frame if frame.ndim == 2 and frame.shape == (height * 3 // 2, width) else to_i420(frame, width, height)
    out = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
    out.pts = pts
    out.time_base = Fraction(1, CLOCK_HZ)
    return out


class H264Encoder:
    """RGB frames in capture order -> :class:`EncodedFrame` s (each with the index and time it
    was given, whatever delay the encoder has)."""

    def __init__(self, width: int, height: int, fps: float, bitrate: int, codec: str = "libx264") -> None:
        name = h264_codec(codec)
        if width % 2 or height % 2:
            raise UserError(f"video size {width}x{height} must have even width and height for H.264")
        cc = av.CodecContext.create(name, "w")
        cc.width, cc.height, cc.pix_fmt = width, height, "yuv420p"
        cc.time_base = Fraction(1, CLOCK_HZ)
        cc.framerate = Fraction(fps).limit_denominator(1001)
        cc.gop_size = max(1, int(round(fps * KEYFRAME_INTERVAL_S)))
        cc.max_b_frames = 0
        cc.bit_rate = bitrate
        cc.options = encoder_options(name)
        cc.flags |= av.codec.context.Flags.global_header
        cc.open()
        if not cc.extradata:  # the clips' MP4 header and the RTP muxer's stream are made from it
            raise UserError(f"video codec {name!r} gives no SPS/PPS header (global header); use libx264")
        self.cc = cc
        self.width, self.height, self.fps = width, height, fps
        self._key_gate = RateGate(1.0 / KEYFRAME_INTERVAL_S)
        self._last_pts = -1
        self._waiting: dict[int, tuple[int, float]] = {}  # pts -> (index, t_s) until its packet is out

    @property
    def extradata(self) -> bytes:
        return bytes(self.cc.extradata or b"")

    def encode(self, frame: np.ndarray, index: int, t_s: float, keyframe: bool = False) -> list[EncodedFrame]:
        """Encode one frame, I420 at the encoder's size (:func:`to_i420`) or RGB (converted),
        an IDR when ``keyframe`` or when the keyframe interval is due; returns the frames whose
        packets came out."""
        pts = max(int(round(t_s * CLOCK_HZ)), self._last_pts + 1)  # strictly increasing, as RTP needs
        self._last_pts = pts
        vf = to_video_frame(frame, self.width, self.height, pts)
        if self._key_gate.accept(pts / CLOCK_HZ) or keyframe:  # pts: increasing even if t_s is not
            vf.pict_type = av.video.frame.PictureType.I
        self._waiting[pts] = (index, t_s)
        if len(self._waiting) > MAX_WAITING:  # an encoder that drops frames must not grow this
            del self._waiting[next(iter(self._waiting))]
        return self._frames(self.cc.encode(vf))

    def flush(self) -> list[EncodedFrame]:
        return self._frames(self.cc.encode(None))

    def _frames(self, packets: Iterable[av.Packet]) -> list[EncodedFrame]:
        out = []
        for p in packets:
            if p.pts is None or p.dts is None:  # an encoder's packets are stamped; a clip needs both
                raise RuntimeError("H.264 encoder returned a packet without pts/dts")
            index, t_s = self._waiting.pop(p.pts, (-1, p.pts / CLOCK_HZ))
            out.append(EncodedFrame(index, t_s, (EncodedPacket(p.pts, p.dts, bool(p.is_keyframe), bytes(p)),)))
        return out


def remux_stream(
    container: av.container.OutputContainer, extradata: bytes, width: int, height: int
) -> av.video.stream.VideoStream:
    """A stream of ``container`` for packets already encoded (no encoder is opened for it): its
    codec parameters come from the encoder's own SPS/PPS."""
    with av.open(io.BytesIO(extradata), format="h264") as headers:
        stream = container.add_stream_from_template(headers.streams.video[0])
    stream.codec_context.width, stream.codec_context.height = width, height
    stream.codec_context.extradata = extradata
    stream.time_base = Fraction(1, CLOCK_HZ)
    return stream


def to_av_packet(p: EncodedPacket, stream: av.video.stream.VideoStream, offset: int = 0) -> av.Packet:
    pkt = av.Packet(p.data)
    pkt.pts, pkt.dts = p.pts - offset, p.dts - offset
    pkt.is_keyframe = p.keyframe
    pkt.time_base = Fraction(1, CLOCK_HZ)
    pkt.stream = stream
    return pkt
