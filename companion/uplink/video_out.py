"""Per-camera-frame video output: one H.264 encoder feeding the clip ring and the RTP uplink.

Built lazily on the first frame (the camera's size is known then). :meth:`VideoOut.frame` is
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
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from companion.config import ClipsConfig, UplinkConfig
from companion.uplink.clips import ClipWriter, no_clip_state
from companion.uplink.h264 import EncodedFrame, H264Encoder
from companion.uplink.policy import Ledger, UplinkPolicy
from companion.uplink.ring import EncodedRing
from companion.uplink.rtp import RtpSender

log = logging.getLogger(__name__)

# extra seconds of ring beyond the 2w clip: covers the keyframe lead and the analysis latency
RING_MARGIN_S = 12.0


def even(n: int) -> int:
    return max(2, n - n % 2)


@dataclass(frozen=True)
class _Stream:
    """What is built from the first frame: the encoder and what takes its packets."""

    encoder: H264Encoder
    sender: RtpSender | None
    clips: ClipWriter | None


class VideoOut:
    def __init__(
        self,
        uplink: UplinkConfig,
        clips: ClipsConfig,
        clips_dir: Path,
        sdp_path: Path,
        camera_fps: float,
        on_clip: Callable[[int, str, str], None] = no_clip_state,
    ) -> None:
        self.ucfg, self.ccfg = uplink, clips
        self.on_clip = on_clip  # (seq, state, detail): the event log's clip notes
        self.clips_dir, self.sdp_path = clips_dir, sdp_path
        self.fps = camera_fps
        span = 2 * uplink.window_s + RING_MARGIN_S
        self.policy = UplinkPolicy(uplink.base_fps, uplink.window_s, history_s=span)
        self.ring = EncodedRing(span)
        self._stream: _Stream | None = None
        self._live: dict[int, bool] = {}  # frame index -> sent live, until its packets are out
        self._prev_sent = False  # the receiver has the previous frame: this one may predict from it
        self.send_errors = 0
        self._closed = False

    def _setup(self, w: int, h: int) -> _Stream | None:
        if not (self.ucfg.enabled or self.ccfg.enabled):
            return None
        # one stream for both: the uplink's size and bit rate (the clips are its frames, at the full rate)
        w, h = even(self.ucfg.width or w), even(self.ucfg.height or h)
        encoder = H264Encoder(w, h, self.fps, self.ucfg.bitrate, self.ucfg.codec)
        clips = None
        if self.ccfg.enabled:
            clips = ClipWriter(
                self.clips_dir,
                w,
                h,
                self.fps,
                self.ucfg.window_s,
                self.ccfg.max_count,
                self.ccfg.max_bytes,
                self.on_clip,
            )
        sender = None
        if self.ucfg.enabled:
            sender = RtpSender(self.ucfg.host, self.ucfg.port, encoder.extradata, w, h)
            log.info(
                "uplink: RTP/H.264 %dx%d to %s:%d (SDP %s), base %.2f FPS, +-%.1f s at full rate",
                w,
                h,
                self.ucfg.host,
                self.ucfg.port,
                self.sdp_path,
                self.ucfg.base_fps,
                self.ucfg.window_s,
            )
        return _Stream(encoder, sender, clips)

    @property
    def encoder(self) -> H264Encoder | None:
        return self._stream.encoder if self._stream is not None else None

    @property
    def sender(self) -> RtpSender | None:
        """The live uplink once the first frame has set it up (its size is the stream's)."""
        return self._stream.sender if self._stream is not None else None

    def frame(self, index: int, t_s: float, rgb: np.ndarray) -> bool:
        """Offer one camera frame; returns whether it goes out live."""
        if self._stream is None and not self._closed:
            self._stream = self._setup(rgb.shape[1], rgb.shape[0])
        live = self.policy.on_frame(index, t_s)
        st = self._stream
        if st is None:
            return live
        self._live[index] = live
        # a live frame after one the receiver did not get starts a run: an IDR, so it decodes
        run_start = st.sender is not None and live and not self._prev_sent
        self._take(st, st.encoder.encode(rgb, index, t_s, keyframe=run_start))
        if st.clips is not None and st.clips.pending:
            st.clips.poll(self.ring, st.encoder.extradata)
        return live

    def _take(self, st: _Stream, frames: list[EncodedFrame]) -> None:
        for f in frames:
            if st.clips is not None:
                self.ring.add(f)
            live = self._live.pop(f.index, False)
            sent = False
            if live and st.sender is not None:
                try:
                    st.sender.send(f.packets)
                    sent = True
                except (av.FFmpegError, OSError) as exc:  # e.g. the tether's network is down
                    self.send_errors += 1
                    if self.send_errors == 1 or self.send_errors % 100 == 0:
                        log.warning(
                            "uplink: sending to %s:%d failed (%s); %d failures so far",
                            self.ucfg.host,
                            self.ucfg.port,
                            exc,
                            self.send_errors,
                        )
            self._prev_sent = sent

    def trigger(self, seq: int, t_star: float) -> Path | None:
        clips = self._stream.clips if self._stream is not None else None
        owed = self.policy.on_trigger(t_star, replay_past=clips is not None)
        log.debug("trigger #%d: %d past frames go up in the clip", seq, len(owed))
        return clips.schedule(seq, t_star) if clips is not None else None

    def ledger(self) -> Ledger:
        return self.policy.ledger()

    def close(self) -> None:
        st, self._stream, self._closed = self._stream, None, True
        if st is None:
            return
        try:
            self._take(st, st.encoder.flush())
            if st.clips is not None:
                st.clips.poll(self.ring, st.encoder.extradata, final=True)
        finally:
            if st.sender is not None:
                st.sender.close()
