"""Per-camera-frame video output: one H.264 encoder feeding the clip ring and the RTP uplink.

Built on the first frame (the camera's size is known then). :meth:`VideoOut.frame` is
called for every camera frame in capture order: the rate policy says whether the frame goes up
live, the encoder encodes it once (an IDR when it starts a run of live frames, see
:mod:`companion.uplink.h264`), its packets go into the ring (event clips) and, when live, to
the RTP sender. :meth:`VideoOut.trigger` when a trigger is confirmed (returns the clip path
that will hold it); :meth:`VideoOut.close` writes pending clips with what the ring holds and
closes the stream. The SDP file (``sdp_path``) is the daemon's, written before the first frame.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np

from companion.config import ClipsConfig, UplinkConfig
from companion.uplink.clips import ClipWriter, no_clip_state
from companion.uplink.h264 import MAX_WAITING, EncodedFrame, H264Encoder
from companion.uplink.policy import Ledger, UplinkPolicy
from companion.uplink.ring import EncodedRing
from companion.uplink.rtp import RtpSender

log = logging.getLogger(__name__)

# extra seconds of ring beyond the 2w clip: covers the keyframe lead and the analysis latency
RING_MARGIN_S = 12.0


def even(n: int) -> int:
    return max(2, n - n % 2)


class VideoOut:
    """Built on the first camera frame (``size`` is its width and height), complete from then on:
    the encoder when the uplink or the clips are on, the RTP sender when the uplink is, the clip
    writer when the clips are."""

    def __init__(
        self,
        uplink: UplinkConfig,
        clips: ClipsConfig,
        clips_dir: Path,
        sdp_path: Path,
        camera_fps: float,
        size: tuple[int, int],
        on_clip: Callable[[int, str, str], None] = no_clip_state,
    ) -> None:
        self.ucfg, self.ccfg = uplink, clips
        self.on_clip = on_clip  # (seq, state, detail): the event log's clip notes
        self.clips_dir, self.sdp_path = clips_dir, sdp_path
        self.fps = camera_fps
        span = 2 * uplink.window_s + RING_MARGIN_S
        self.policy = UplinkPolicy(uplink.base_fps, uplink.window_s, history_s=span)
        self.ring = EncodedRing(span)
        # one stream for both: the uplink's size and bit rate (the clips are its frames, at the full rate)
        w, h = even(uplink.width or size[0]), even(uplink.height or size[1])
        self.width, self.height = w, h
        on = uplink.enabled or clips.enabled
        self.encoder = H264Encoder(w, h, camera_fps, uplink.bitrate, uplink.codec) if on else None
        self.clips = (
            ClipWriter(clips_dir, w, h, camera_fps, uplink.window_s, clips.max_count, clips.max_bytes, on_clip)
            if clips.enabled
            else None
        )
        self.sender: RtpSender | None = None
        if self.encoder is not None and uplink.enabled:
            self.sender = RtpSender(uplink.host, uplink.port, self.encoder.extradata, w, h)
            log.info(
                "uplink: RTP/H.264 %dx%d to %s:%d (SDP %s), base %.2f FPS, +-%.1f s at full rate",
                w, h, uplink.host, uplink.port, sdp_path, uplink.base_fps, uplink.window_s,
            )  # fmt: skip
        self._live: dict[int, bool] = {}  # frame index -> sent live, until its packets are out
        self._prev_sent = False  # the receiver has the previous frame: this one may predict from it
        self.send_errors = 0
        self._closed = False

    def frame(self, index: int, t_s: float, rgb: np.ndarray) -> bool:
        """Offer one camera frame; returns whether it goes out live."""
        live = self.policy.on_frame(index, t_s)
        if self.encoder is None or self._closed:
            return live
        self._live[index] = live
        if len(self._live) > MAX_WAITING:  # a frame the encoder dropped never comes out
            del self._live[next(iter(self._live))]
        # a live frame after one the receiver did not get starts a run: an IDR, so it decodes
        run_start = self.sender is not None and live and not self._prev_sent
        self._take(self.encoder.encode(rgb, index, t_s, keyframe=run_start))
        if self.clips is not None and self.clips.pending:
            self.clips.poll(self.ring, self.encoder.extradata)
        return live

    def _take(self, frames: list[EncodedFrame]) -> None:
        for f in frames:
            if self.clips is not None:
                self.ring.add(f)
            live = self._live.pop(f.index, False)
            sent = False
            if live and self.sender is not None:
                try:
                    self.sender.send(f.packets)
                    sent = True
                except (av.FFmpegError, OSError) as exc:  # e.g. the tether's network is down
                    self.send_errors += 1
                    if self.send_errors == 1 or self.send_errors % 100 == 0:
                        log.warning(
                            "uplink: sending to %s:%d failed (%s); %d failures so far",
                            self.ucfg.host, self.ucfg.port, exc, self.send_errors,
                        )  # fmt: skip
            self._prev_sent = sent

    def trigger(self, seq: int, t_star: float) -> Path | None:
        owed = self.policy.on_trigger(t_star, replay_past=self.clips is not None)
        log.debug("trigger #%d: %d past frames go up in the clip", seq, len(owed))
        return self.clips.schedule(seq, t_star) if self.clips is not None else None

    def ledger(self) -> Ledger:
        return self.policy.ledger()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.encoder is not None:
                self._take(self.encoder.flush())
                if self.clips is not None:
                    self.clips.poll(self.ring, self.encoder.extradata, final=True)
        finally:
            if self.sender is not None:
                self.sender.close()
