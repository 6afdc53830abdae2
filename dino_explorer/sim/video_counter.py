"""Count the video frames a ground station receives: the RTP/H.264 uplink (PyAV, from the SDP)
and the event clips, and measure the bandwidth saving ratio from them.

Live frames are identified by their RTP presentation time (90 kHz, relative to the first
packet received); a clip's frames by their MP4 time (relative to the clip's first frame). Both
come from the companion's capture time stamps, so a clip lines up with the live stream at the
offset where their time stamps coincide (:func:`align_offset`); frames present in both are
counted once. BSR = 1 - received / produced, produced = the camera frames between the first and
the last frame received (at the camera rate) — the tail after the last received frame, less
than one base period, is not counted on either side.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from dino_explorer.companion.uplink.rtp import CLOCK_HZ

log = logging.getLogger(__name__)

READ_TIMEOUT_S = 3.0


def _time_base(stream: av.video.stream.VideoStream, source: Path) -> Fraction:
    """The stream's time base; a stream without one has no timestamps to count by."""
    if stream.time_base is None:
        raise ValueError(f"{source}: the video stream has no time base")
    return stream.time_base


def decode_pts(path: Path) -> list[int]:
    """Presentation times (90 kHz ticks from the first frame) of every frame of a video file."""
    out: list[int] = []
    with av.open(str(path)) as c:
        st = c.streams.video[0]
        scale = float(_time_base(st, path)) * CLOCK_HZ
        for f in c.decode(st):
            if f.pts is not None:
                out.append(int(round(f.pts * scale)))
    if out:
        first = out[0]
        out = [p - first for p in out]
    return out


def align_offset(live: np.ndarray, clip: np.ndarray, tol: int = 2) -> int | None:
    """Offset ``d`` (ticks) with ``clip + d`` matching the most live time stamps (>= 2 matches)."""
    if len(live) == 0 or len(clip) == 0:
        return None
    diffs = (live[None, :] - clip[:, None]).ravel()
    width = 2 * max(1, tol) + 1
    counts = Counter((diffs // width).tolist())
    best, n = counts.most_common(1)[0]
    if n < 2:
        return None
    near = diffs[np.abs(diffs // width - best) <= 1]
    return int(np.median(near[np.abs(near - np.median(near)) <= width]))


@dataclass(frozen=True)
class FrameCount:
    live: int  # distinct frames over RTP
    clip_only: int  # clip frames inside a trigger window that did not also come live
    produced: int  # camera frames between the first and the last frame received
    camera_fps: float
    unaligned_clips: int
    clip_padding: int = 0  # clip frames outside every trigger window (the clip starts at a keyframe)

    @property
    def received(self) -> int:
        return self.live + self.clip_only

    @property
    def bsr(self) -> float | None:
        return None if self.produced <= 0 else 1.0 - self.received / self.produced


def _new_times(known: np.ndarray, cand: np.ndarray, tol: int) -> np.ndarray:
    """The values of ``cand`` with no value of sorted ``known`` within ``tol`` ticks."""
    if len(known) == 0:
        return cand
    pos = np.searchsorted(known, cand)
    left = np.abs(cand - known[np.clip(pos - 1, 0, len(known) - 1)])
    right = np.abs(known[np.clip(pos, 0, len(known) - 1)] - cand)
    return cand[np.minimum(left, right) > tol]


def count_frames(
    live_pts: list[int],
    clips_pts: list[list[int]],
    camera_fps: float,
    span: tuple[int, int] | None = None,
    untimed: int = 0,
    tol: int = 2,
    windows: list[tuple[int, int]] | None = None,
    span_only: bool = False,
) -> FrameCount:
    """Union of live and (aligned) clip frames on the live clock; see the module doc.

    Frames are told apart by their time stamps (equal within ``tol`` ticks = the same frame), not
    by camera-rate slots: capture times jitter. ``span`` (ticks, the companion's clock) widens the
    production interval, e.g. to the first and last analysis frame the companion reported;
    ``untimed`` live frames came without a time stamp (FFmpeg gives the first RTP frame none)
    and are counted as received. With ``windows`` (ticks: ``[t* - w, t* + w]`` per trigger),
    clip frames outside every window are counted apart as ``clip_padding``: a clip is cut at the
    keyframe before its window, and the policy (and BSR) count only the window's frames.
    With ``span_only`` the production interval is ``span`` alone.
    """
    period = CLOCK_HZ / camera_fps
    live = np.unique(np.asarray(live_pts, dtype=np.int64))
    bounds: list[int] = [int(live[0]), int(live[-1])] if len(live) else []
    if span is not None:
        bounds += [int(span[0]), int(span[1])]
    known = live.copy()
    n_extra = n_pad = 0
    unaligned = 0
    for pts in clips_pts:
        clip = np.unique(np.asarray(pts, dtype=np.int64))
        d = align_offset(live, clip, tol)
        if d is None:
            unaligned += 1
            continue
        new = _new_times(known, clip + d, tol)
        if windows:
            inside = np.zeros(len(new), dtype=bool)
            for lo, hi in windows:
                inside |= (new >= lo - tol) & (new <= hi + tol)
            n_pad += int((~inside).sum())
            new = new[inside]
        n_extra += len(new)
        known = np.sort(np.concatenate([known, new]))
        bounds += [int(clip[0] + d), int(clip[-1] + d)]
    if span_only and span is not None:
        bounds = [int(span[0]), int(span[1])]
    produced = int(round((max(bounds) - min(bounds)) / period)) + 1 if bounds else 0
    return FrameCount(len(live) + untimed, n_extra, produced, camera_fps, unaligned, n_pad)


class RtpFrameCounter:
    """Thread decoding the RTP uplink described by an SDP file; records every frame's pts."""

    def __init__(self, sdp_path: Path, open_timeout_s: float = 60.0) -> None:
        self.sdp_path = Path(sdp_path)
        self.open_timeout_s = open_timeout_s
        self.pts: list[int] = []
        self.decoded = 0
        self.last_frame_wall: float | None = None
        self.size: tuple[int, int] | None = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.untimed = 0
        self._thread = threading.Thread(target=self._run, name="ground-rtp", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = READ_TIMEOUT_S + 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)

    def snapshot(self) -> list[int]:
        with self._lock:
            return list(self.pts)

    def _open(self) -> av.container.InputContainer:
        return av.open(
            str(self.sdp_path),
            format="sdp",
            options={
                "protocol_whitelist": "file,rtp,udp",
                "reorder_queue_size": "64",
                "analyzeduration": "0",
                "probesize": "32",
                "fpsprobesize": "0",
            },
            timeout=(self.open_timeout_s, READ_TIMEOUT_S),
        )

    def _run(self) -> None:
        container = None
        try:
            while not self._stop.is_set() and container is None:
                try:
                    container = self._open()
                except (av.FFmpegError, OSError) as exc:
                    log.info("uplink %s: no stream yet (%s)", self.sdp_path, exc)
                    self._stop.wait(0.5)
            while container is not None and not self._stop.is_set():
                try:
                    self._decode(container)
                    return  # end of stream
                except av.ExitError:
                    continue  # read timeout (silence between base-rate frames): keep going
                except (av.FFmpegError, OSError) as exc:
                    log.warning("uplink read error (%s); continuing", exc)
        except BaseException as exc:  # surfaced by the owner
            self.error = exc
        finally:
            if container is not None:
                container.close()

    def _decode(self, container: av.container.InputContainer) -> None:
        st = container.streams.video[0]
        st.codec_context.thread_count = 1  # frame threading would hold frames back
        scale = float(_time_base(st, self.sdp_path)) * CLOCK_HZ
        for frame in container.decode(st):
            with self._lock:
                if frame.pts is None:
                    self.untimed += 1
                else:
                    self.pts.append(int(round(frame.pts * scale)))
                self.decoded += 1
                self.last_frame_wall = time.monotonic()
                self.size = (frame.width, frame.height)
            if self._stop.is_set():
                return
