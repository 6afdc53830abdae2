"""Per-camera-frame video output: the RTP uplink and the event clips, each frame encoded at most once
where it can be, and only when something takes it.

Built on the first frame (the camera's size is known then). :meth:`VideoOut.frame` is called
for every camera frame in capture order. The frame goes into the ring of raw frames (the clips'
seconds before their trigger is confirmed); the rate policy says whether it goes up live; the
live encoder encodes it only when it goes up live or a pending clip covers it (an IDR when it
starts a run of live frames or a clip's live part, see :mod:`dino_explorer.companion.uplink.h264`), and its
packets go to the RTP sender and those clips. The x264 encode of every camera frame was most of
the daemon's CPU besides the DINO encoder (docs/performance.md); at the base rate nearly every
frame is now kept raw for a few seconds and dropped. :meth:`VideoOut.trigger` when a trigger is
confirmed (returns the clip path that will hold it): the clip encodes its past frames from the
ring, :data:`CLIP_FRAMES_PER_FRAME` per camera frame. :meth:`VideoOut.close` writes pending clips
with what there is and closes the stream. The SDP file (``sdp_path``) is the daemon's, written
before the first frame.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np

from dino_explorer.companion.config import ClipsConfig, UplinkConfig
from dino_explorer.companion.uplink.clips import ClipWriter, no_clip_state
from dino_explorer.companion.uplink.h264 import MAX_WAITING, EncodedFrame, H264Encoder, to_i420
from dino_explorer.companion.uplink.policy import Ledger, UplinkPolicy
from dino_explorer.companion.uplink.ring import FrameRing, seconds_held
from dino_explorer.companion.uplink.rtp import RtpSender

log = logging.getLogger(__name__)

# seconds of raw frames beyond a clip's w before its trigger: the analysis latency (one sample
# late, plus the worker's queue) until the trigger is confirmed
RING_MARGIN_S = 5.0
# a clip's past frames encoded per camera frame: a backlog of w + latency seconds drains in
# about a quarter of that time, and no camera frame waits for more than a few encodes
CLIP_FRAMES_PER_FRAME = 4


def even(n: int) -> int:
    return max(2, n - n % 2)


class VideoOut:
    """Built on the first camera frame (``size`` is its width and height), complete from then on:
    the full-rate encoder when the uplink or the clips are on, the RTP sender and the base-rate
    encoder when the uplink is, the ring and the clip writer when the clips are."""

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
        need_s = uplink.window_s + RING_MARGIN_S  # what the ring keeps and the policy remembers
        self.policy = UplinkPolicy(uplink.base_fps, uplink.window_s, history_s=need_s)
        # one size for the uplink and the clips; the clips have the full-rate encoder's settings
        w, h = even(uplink.width or size[0]), even(uplink.height or size[1])
        self.width, self.height = w, h
        self.ring = FrameRing(need_s, clips.ring_mb << 20)
        on = uplink.enabled or clips.enabled

        def make_encoder() -> H264Encoder:
            return H264Encoder(w, h, camera_fps, uplink.bitrate, uplink.codec)

        self.encoder = make_encoder() if on else None
        c = clips
        self.clips = (
            ClipWriter(clips_dir, w, h, camera_fps, uplink.window_s, c.max_count, c.max_bytes, make_encoder, on_clip)
            if c.enabled
            else None
        )
        if self.clips is not None:
            held = seconds_held(self.ring.max_bytes, w * h * 3 // 2, camera_fps)
            if held < need_s:
                log.warning(
                    "clips: [clips] ring_mb = %d holds %.1f s of %dx%d at %.0f FPS, a clip needs %.1f s before "
                    "its trigger is confirmed: clips start later than t* - %.1f s",
                    clips.ring_mb, held, w, h, camera_fps, need_s, uplink.window_s,
                )  # fmt: skip
        self.sender: RtpSender | None = None
        # the base-rate frames through an encoder of their own: x264's average bit rate gives
        # each frame bitrate / FPS bits, so one encoder at the camera's rate gave a base-rate
        # frame (which comes a second after the last) a thirtieth of a second's bits, 29 dB
        # PSNR instead of 37 (docs/performance.md). This one's per-frame budget is base_bitrate /
        # base_fps; its nominal rate stays the camera's, so both encoders write the same SPS
        # timing and a receiver sees one stream.
        self.base_encoder: H264Encoder | None = None
        if self.encoder is not None and uplink.enabled:
            self.sender = RtpSender(uplink.host, uplink.port, self.encoder.extradata, w, h)
            per_frame = uplink.base_bitrate / min(uplink.base_fps, camera_fps)
            self.base_encoder = H264Encoder(w, h, camera_fps, int(per_frame * camera_fps), uplink.codec)
            log.info(
                "uplink: RTP/H.264 %dx%d to %s:%d (SDP %s), base %.2f FPS, +-%.1f s at full rate",
                w, h, uplink.host, uplink.port, sdp_path, uplink.base_fps, uplink.window_s,
            )  # fmt: skip
        self._live: dict[int, bool] = {}  # frame index -> sent live, until its packets are out
        # a P-frame decodes only if the receiver's last picture is its encoder's last one
        self._encoded_last: dict[int, int] = {}  # id(encoder) -> index of the last frame it encoded
        self._receiver_has: tuple[int, int] | None = None  # (id(encoder), index) of the last frame sent
        self._last = (-1, -float("inf"))  # (index, t_s) of the last frame offered
        self.send_errors = 0
        self._closed = False

    def frame(self, index: int, t_s: float, rgb: np.ndarray) -> bool:
        """Offer one camera frame; returns whether it goes out live."""
        live = self.policy.on_frame(index, t_s)
        self._last = (index, t_s)
        if self.encoder is None or self._closed:
            return live
        clips = self.clips
        up = live and self.sender is not None
        if clips is None and not up:
            return live
        yuv = to_i420(rgb, self.width, self.height)  # the size and format both encoders and the ring take
        if clips is not None:
            self.ring.add(index, t_s, yuv)
        for_clip = clips is not None and clips.wants(index, t_s)
        if up or for_clip:
            self._live[index] = up
            if len(self._live) > MAX_WAITING:  # a frame the encoder dropped never comes out
                del self._live[next(iter(self._live))]
            enc = self.encoder
            if up and not for_clip and self.base_encoder is not None and not self.policy.in_window(t_s):
                enc = self.base_encoder
            # an IDR where the receiver's last picture is not this encoder's last one (a run of
            # live frames starts, or the other encoder's frames went up in between) and where a
            # clip's live part starts: each then decodes without the frames before it
            chained = self._receiver_has == (id(enc), self._encoded_last.get(id(enc), -1))
            key = (up and not chained) or (clips is not None and clips.starts(index, t_s))
            self._encoded_last[id(enc)] = index
            self._take(enc, enc.encode(yuv, index, t_s, keyframe=key))
        if clips is not None and clips.pending:
            clips.work(CLIP_FRAMES_PER_FRAME)
            clips.poll(t_s, self.encoder.extradata)
        return live

    def _take(self, enc: H264Encoder, frames: list[EncodedFrame]) -> None:
        for f in frames:
            if self.clips is not None and enc is self.encoder:
                self.clips.take(f)
            live = self._live.pop(f.index, False)
            if live and self.sender is not None:
                try:
                    self.sender.send(f.packets)
                    self._receiver_has = (id(enc), f.index)
                except (av.FFmpegError, OSError) as exc:  # e.g. the tether's network is down
                    self._receiver_has = None
                    self.send_errors += 1
                    if self.send_errors == 1 or self.send_errors % 100 == 0:
                        log.warning(
                            "uplink: sending to %s:%d failed (%s); %d failures so far",
                            self.ucfg.host, self.ucfg.port, exc, self.send_errors,
                        )  # fmt: skip

    def trigger(self, seq: int, t_star: float) -> Path | None:
        owed = self.policy.on_trigger(t_star, replay_past=self.clips is not None)
        log.debug("trigger #%d: %d past frames go up in the clip", seq, len(owed))
        if self.clips is None:
            return None
        return self.clips.schedule(seq, t_star, self.ring, self._last[0])

    def ledger(self) -> Ledger:
        return self.policy.ledger()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.base_encoder is not None:
                self._take(self.base_encoder, self.base_encoder.flush())
            if self.encoder is not None:
                self._take(self.encoder, self.encoder.flush())
                if self.clips is not None:
                    self.clips.poll(self._last[1], self.encoder.extradata, final=True)
        finally:
            if self.sender is not None:
                self.sender.close()
