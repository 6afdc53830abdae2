"""Per-camera-frame video output: ring encoder, rate policy + ledger, RTP sender, event clips.

Built lazily on the first frame (the camera's size is known then). :meth:`VideoOut.frame` is
called for every camera frame in capture order; :meth:`VideoOut.trigger` when a trigger is
confirmed (returns the clip path that will hold it); :meth:`VideoOut.close` writes pending
clips with what the ring holds and closes the stream.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np

from companion.config import ClipsConfig, UplinkConfig
from companion.uplink.clips import ClipWriter, no_clip_state
from companion.uplink.policy import Ledger, UplinkPolicy
from companion.uplink.ring import EncodedFrame, EncodedRing, H264Encoder
from companion.uplink.rtp import RtpH264Sender

log = logging.getLogger(__name__)

# extra seconds of ring beyond the 2w clip: covers the keyframe lead and the analysis latency
RING_MARGIN_S = 12.0


def even(n: int) -> int:
    return max(2, n - n % 2)


class VideoOut:
    def __init__(self, uplink: UplinkConfig, clips: ClipsConfig, clips_dir: Path, sdp_path: Path,
                 camera_fps: float, on_clip: Callable[[int, str, str], None] = no_clip_state) -> None:
        self.ucfg, self.ccfg = uplink, clips
        self.on_clip = on_clip  # (seq, state, detail): the event log's clip notes
        self.clips_dir, self.sdp_path = clips_dir, sdp_path
        self.fps = camera_fps
        span = 2 * uplink.window_s + RING_MARGIN_S
        self.policy = UplinkPolicy(uplink.base_fps, uplink.window_s, history_s=span)
        self.ring = EncodedRing(span)
        self.encoder: H264Encoder | None = None
        self.sender: RtpH264Sender | None = None
        self.clips: ClipWriter | None = None
        self.send_errors = 0

    def _setup(self, w: int, h: int) -> None:
        w, h = even(w), even(h)
        if self.ccfg.enabled:
            self.encoder = H264Encoder(w, h, self.fps, self.ccfg.bitrate, self.ucfg.codec)
            self.clips = ClipWriter(self.clips_dir, w, h, self.fps, self.ucfg.window_s,
                                    self.ccfg.max_count, self.ccfg.max_bytes, self.on_clip)
        if self.ucfg.enabled:
            uw, uh = even(self.ucfg.width or w), even(self.ucfg.height or h)
            self.sender = RtpH264Sender(self.ucfg.host, self.ucfg.port, uw, uh, self.fps,
                                        self.ucfg.codec, self.ucfg.bitrate, self.sdp_path)
            log.info("uplink: RTP/H.264 %dx%d to %s:%d (SDP %s), base %.2f FPS, +-%.1f s at full rate",
                     uw, uh, self.ucfg.host, self.ucfg.port, self.sdp_path, self.ucfg.base_fps,
                     self.ucfg.window_s)

    def frame(self, index: int, t_s: float, rgb: np.ndarray) -> bool:
        """Offer one camera frame; returns whether it went out live."""
        if self.encoder is None and self.sender is None and self.clips is None:
            self._setup(rgb.shape[1], rgb.shape[0])
        if self.encoder is not None:
            self.ring.add(EncodedFrame(index, t_s, self.encoder.encode(rgb, t_s)))
        live = self.policy.on_frame(index, t_s)
        if live and self.sender is not None:
            try:
                self.sender.send(rgb, t_s)
            except (av.FFmpegError, OSError) as exc:  # e.g. the tether's network is down
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 100 == 0:
                    log.warning("uplink: sending to %s:%d failed (%s); %d failures so far",
                                self.ucfg.host, self.ucfg.port, exc, self.send_errors)
        if self.clips is not None and self.clips.pending and self.encoder is not None:
            self.clips.poll(self.ring, self.encoder.extradata)
        return live

    def trigger(self, seq: int, t_star: float) -> Path | None:
        owed = self.policy.on_trigger(t_star, replay_past=self.clips is not None)
        log.debug("trigger #%d: %d past frames go up in the clip", seq, len(owed))
        return self.clips.schedule(seq, t_star) if self.clips is not None else None

    def ledger(self) -> Ledger:
        return self.policy.ledger()

    def close(self) -> None:
        try:
            if self.clips is not None and self.encoder is not None:
                self.clips.poll(self.ring, self.encoder.extradata, final=True)
        finally:
            if self.sender is not None:
                self.sender.close()
                self.sender = None
