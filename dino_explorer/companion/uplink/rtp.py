"""Live video uplink: H.264 over RTP/UDP with PyAV, plus the SDP file receivers open.

:class:`RtpSender` sends packets already encoded by :class:`~dino_explorer.companion.uplink.h264.H264Encoder`
(the daemon's full-rate and base-rate encoders, whose full-rate packets also go to the clips); FFmpeg's
``rtp`` muxer packetises them (RFC 6184, packetization-mode 1). The packet's pts (capture
time, 90 kHz) is the RTP timestamp, so a stream at a variable rate (1 FPS base, full rate
around events) plays with the right timing. :class:`RtpH264Sender` is encoder + sender for a
stream that sends every frame it encodes (the simulated camera, tests).

Receive with ``ffplay -protocol_whitelist file,rtp,udp -i uplink.sdp`` or
``ffmpeg -protocol_whitelist file,rtp,udp -i uplink.sdp ...``; QGroundControl listens where the
daemon's camera component says (``[uplink] port``, 5620: 5600 is BlueOS's camera manager's).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

import av
import numpy as np

from dino_explorer.companion.diskreserve import NO_SPACE
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.uplink.h264 import CLOCK_HZ, EncodedPacket, H264Encoder, remux_stream, to_av_packet

log = logging.getLogger(__name__)

PAYLOAD_TYPE = 96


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


def write_sdp(path: Path, host: str, port: int) -> bool:
    """Write the SDP (atomically: a full disk leaves the last one whole); False, with a WARNING,
    when the disk is full -- the daemon runs on, receivers use the SDP they have."""
    tmp = path.with_name(path.name + ".part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(sdp_text(host, port), encoding="ascii")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno in NO_SPACE:
            log.warning("uplink SDP %s cannot be written: the disk is full (the last one is kept)", path)
            return False
        raise UserError(f"[uplink].sdp_path {path}: cannot be written ({exc.strerror or exc})") from None
    log.info("uplink SDP written to %s", path)
    return True


class RtpSender:
    """Send encoded H.264 packets (of one encoder, in its order) as RTP over UDP to ``host:port``."""

    def __init__(self, host: str, port: int, extradata: bytes, width: int, height: int) -> None:
        if not 1 <= port <= 65535:
            raise UserError(f"uplink port {port} is out of range [1, 65535]")
        self.host, self.port = host, port
        self.width, self.height = width, height
        try:
            self._out = av.open(
                f"rtp://{host}:{port}",
                mode="w",
                format="rtp",
                # send_bye: an RTCP BYE at close, so a receiver (ffmpeg) ends the stream then
                options={"payload_type": str(PAYLOAD_TYPE), "rtpflags": "send_bye"},
            )
        except (av.FFmpegError, OSError) as exc:
            raise UserError(f"uplink rtp://{host}:{port}: cannot be opened ({exc})") from None
        self._stream = remux_stream(self._out, extradata, width, height)
        self.frames_sent = 0
        self.packets_sent = 0
        self._closed = False

    def sdp(self) -> str:
        return sdp_text(self.host, self.port)

    def send(self, packets: Iterable[EncodedPacket]) -> int:
        """Send one frame's packets; returns how many were muxed."""
        n = 0
        for p in packets:
            self._out.mux(to_av_packet(p, self._stream))
            n += 1
        self.frames_sent += 1
        self.packets_sent += n
        return n

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._out.close()


class RtpH264Sender:
    """Encode RGB frames and send every one as RTP/H.264 (one encoder, one sender)."""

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
        self.encoder = H264Encoder(width, height, fps, bitrate, codec)
        self.sender = RtpSender(host, port, self.encoder.extradata, width, height)
        self.width, self.height, self.fps = width, height, fps
        if sdp_path is not None:
            write_sdp(Path(sdp_path), host, port)
        self._index = 0

    @property
    def frames_sent(self) -> int:
        return self.sender.frames_sent

    def sdp(self) -> str:
        return self.sender.sdp()

    def send(self, frame_rgb: np.ndarray, pts_s: float) -> int:
        """Encode and send one frame; returns the number of packets muxed."""
        self._index += 1
        return sum(self.sender.send(f.packets) for f in self.encoder.encode(frame_rgb, self._index - 1, pts_s))

    def close(self) -> None:
        try:
            for f in self.encoder.flush():
                self.sender.send(f.packets)
        finally:
            self.sender.close()
