"""Live video uplink: H.264 over RTP/UDP with PyAV, plus the SDP file receivers open.

The encoder is libx264 (``tune=zerolatency``, no B-frames, SPS/PPS repeated in-band before
every keyframe so a receiver that joins late decodes from the next keyframe) or the Raspberry
Pi's ``h264_v4l2m2m``. FFmpeg's ``rtp`` muxer packetises (RFC 6184, packetization-mode 1).
The caller paces frames in real time; ``pts_s`` is the frame's capture time in seconds and
goes into the 90 kHz RTP clock, so a stream at a variable rate (1 FPS base, full rate around
events) plays with the right timing.

Receive with ``ffplay -protocol_whitelist file,rtp,udp -i uplink.sdp`` or
``ffmpeg -protocol_whitelist file,rtp,udp -i uplink.sdp ...``; QGroundControl listens on UDP
5600 for RTP/H.264 by default.
"""

from __future__ import annotations

import logging
import typing
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path
from typing import Literal

import av
import numpy as np

from companion.errors import UserError

log = logging.getLogger(__name__)

DEFAULT_PORT = 5600
PAYLOAD_TYPE = 96
CLOCK_HZ = 90_000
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


def sdp_text(host: str, port: int, payload_type: int = PAYLOAD_TYPE) -> str:
    """A session description for one H.264 RTP stream to ``host:port``."""
    return (
        "v=0\r\n"
        f"o=- 0 0 IN IP4 {host}\r\n"
        "s=DINO-Explorer uplink\r\n"
        f"c=IN IP4 {host}\r\n"
        "t=0 0\r\n"
        f"m=video {port} RTP/AVP {payload_type}\r\n"
        f"a=rtpmap:{payload_type} H264/{CLOCK_HZ}\r\n"
        f"a=fmtp:{payload_type} packetization-mode=1\r\n"
    )


def encoder_options(codec: str, fps: float) -> dict[str, str]:
    if codec == "libx264":
        gop = max(1, int(round(fps)))
        return {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "x264-params": f"repeat-headers=1:keyint={gop}:min-keyint={gop}:scenecut=0:bframes=0",
        }
    return {}


def make_video_stream(
    container: av.container.OutputContainer,
    codec: str,
    width: int,
    height: int,
    fps: float,
    bitrate: int,
) -> av.video.stream.VideoStream:
    """An H.264 encoder stream with a 90 kHz time base (shared by the RTP sender and the ring)."""
    name = h264_codec(codec)
    if width % 2 or height % 2:
        raise UserError(f"video size {width}x{height} must have even width and height for H.264")
    stream = container.add_stream(name, rate=Fraction(fps).limit_denominator(1001), options=encoder_options(codec, fps))
    stream.width, stream.height = width, height
    stream.pix_fmt = "yuv420p"
    stream.bit_rate = bitrate
    stream.time_base = Fraction(1, CLOCK_HZ)
    stream.codec_context.time_base = Fraction(1, CLOCK_HZ)
    stream.codec_context.gop_size = max(1, int(round(fps)))
    stream.codec_context.max_b_frames = 0
    return stream


def to_video_frame(frame_rgb: np.ndarray, width: int, height: int, pts: int) -> av.VideoFrame:
    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_rgb, dtype=np.uint8), format="rgb24")
    frame = frame.reformat(width=width, height=height, format="yuv420p")
    frame.pts = pts
    frame.time_base = Fraction(1, CLOCK_HZ)
    return frame


class RtpH264Sender:
    """Encode RGB frames to H.264 and send them as RTP over UDP to ``host:port``."""

    def __init__(
        self,
        host: str,
        port: int,
        width: int,
        height: int,
        fps: float,
        codec: str = "libx264",
        bitrate: int = 2_000_000,
        sdp_path: Path | None = None,
    ) -> None:
        if not 1 <= port <= 65535:
            raise UserError(f"uplink port {port} is out of range [1, 65535]")
        self.host, self.port = host, port
        self.width, self.height = width, height
        self.fps = fps
        try:
            self._out = av.open(
                f"rtp://{host}:{port}", mode="w", format="rtp", options={"payload_type": str(PAYLOAD_TYPE)}
            )
        except (av.FFmpegError, OSError) as exc:
            raise UserError(f"uplink rtp://{host}:{port}: cannot be opened ({exc})") from None
        self._stream = make_video_stream(self._out, codec, width, height, fps, bitrate)
        self._last_pts = -1
        self.frames_sent = 0
        self.packets_sent = 0
        self.sdp_path = Path(sdp_path) if sdp_path else None
        if self.sdp_path is not None:
            self.sdp_path.parent.mkdir(parents=True, exist_ok=True)
            self.sdp_path.write_text(self.sdp(), encoding="ascii")
            log.info("uplink SDP written to %s", self.sdp_path)
        self._closed = False

    def sdp(self) -> str:
        return sdp_text(self.host, self.port)

    def _pts(self, pts_s: float) -> int:
        pts = int(round(pts_s * CLOCK_HZ))
        if pts <= self._last_pts:  # RTP timestamps must increase
            pts = self._last_pts + 1
        self._last_pts = pts
        return pts

    def send(self, frame_rgb: np.ndarray, pts_s: float) -> int:
        """Encode and send one frame; returns the number of encoded packets muxed."""
        frame = to_video_frame(frame_rgb, self.width, self.height, self._pts(pts_s))
        packets = self._stream.encode(frame)
        self.frames_sent += 1
        return self.send_encoded(packets)

    def send_encoded(self, packets: Iterable[av.Packet]) -> int:
        n = 0
        for pkt in packets:
            pkt.stream = self._stream
            self._out.mux(pkt)
            n += 1
        self.packets_sent += n
        return n

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.send_encoded(self._stream.encode(None))
        finally:
            self._out.close()
