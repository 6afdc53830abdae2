"""Camera capture (OpenCV) on its own thread -> bounded queue of timestamped RGB frames.

Sources: a device index (``"0"``) or path (``/dev/video0``), a video file, an RTSP/UDP URL, or
an ``.sdp`` file describing an RTP stream (opened with FFmpeg's ``file,rtp,udp`` whitelist).
BGR -> RGB happens once, here. Timestamps are the daemon clock at capture (seconds); a file
played with ``realtime = false`` is stamped with its own presentation times instead and never
drops a frame (for tests and replays). When a live source stops delivering, the thread reports
one drop, retries with exponential back-off (``reconnect_min_s`` doubling to ``reconnect_max_s``,
reset only by a frame) and reports the source back only when a frame arrives again -- a stream
that opens (an ``.sdp`` file always does) but sends nothing is still down. A source that is
unusable is an error, not an end: a file from which no frame decodes (:class:`UserError`, exit
2), a live source that gave no frame within ``first_frame_timeout_s`` of the start
(:class:`~dino_explorer.companion.errors.RetryableError`, exit 1: systemd restarts it). Worker exceptions are
re-raised by :meth:`Camera.check`.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from dino_explorer.companion.config import CameraConfig
from dino_explorer.companion.errors import RetryableError, UserError
from dino_explorer.companion.queues import put_while

log = logging.getLogger(__name__)

SDP_OPTIONS = "protocol_whitelist;file,rtp,udp"
OPEN_TIMEOUT_S = 5.0  # opening a network stream (RTSP handshake, RTP probing)
URL_SCHEMES = ("rtsp://", "rtsps://", "udp://", "rtp://", "http://", "https://", "tcp://")


@dataclass(frozen=True)
class CapturedFrame:
    index: int
    t_s: float
    rgb: np.ndarray


class FrameSource(Protocol):
    """What the daemon needs of a camera."""

    @property
    def fps(self) -> float:
        """Frames per second of the source; 0 while not known (a camera knows once it opened)."""
        ...

    @property
    def realtime(self) -> bool:
        """True: frames come at the source's pace and the analysis skips when it is behind;
        False (a file read as fast as possible): every analysis frame is waited for."""
        ...

    def start(self) -> None: ...
    def get(self, timeout_s: float) -> CapturedFrame | None: ...
    def check(self) -> None: ...
    def stop(self, timeout_s: float = 2.0) -> None: ...
    @property
    def finished(self) -> bool: ...
    def events(self) -> list[tuple[str, str]]: ...


def classify(source: str) -> str:
    """``device`` | ``file`` | ``sdp`` | ``url``; raises UserError for a missing file."""
    if source.isdigit() or source.startswith("/dev/"):
        return "device"
    if source.startswith(URL_SCHEMES):
        return "url"
    p = Path(source).expanduser()
    if not p.is_file():
        raise UserError(
            f"[camera].source = {source!r}: no such file or device "
            "(use a device index, /dev/videoN, a video file, an .sdp file or a URL)"
        )
    return "sdp" if p.suffix.lower() == ".sdp" else "file"


class Camera:
    def __init__(self, cfg: CameraConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.kind = classify(cfg.source)
        self.clock = clock
        self.realtime = cfg.realtime or self.kind not in ("file",)
        self._q: queue.Queue[CapturedFrame] = queue.Queue(maxsize=cfg.queue_size)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._events: list[tuple[str, str]] = []
        self._ev_lock = threading.Lock()
        self._finished = threading.Event()
        self.dropped = 0
        self.captured = 0
        self.size: tuple[int, int] | None = None  # (width, height) once opened
        self.fps: float = 0.0  # source rate once opened (0: unknown)

    # ------------------------------------------------------------------ api
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def get(self, timeout_s: float) -> CapturedFrame | None:
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def check(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    @property
    def finished(self) -> bool:
        """True when a (non-looping) file has ended and every frame was taken; never while an
        error is waiting for :meth:`check` (the thread ending on an error is not an end)."""
        return self._finished.is_set() and self._q.empty() and self._error is None

    def events(self) -> list[tuple[str, str]]:
        """Drain ``(kind, text)`` notices: kind ``drop`` or ``back``."""
        with self._ev_lock:
            out, self._events = self._events, []
        return out

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("camera thread did not stop within %.1f s (blocked in the driver)", timeout_s)
            self._thread = None

    # ------------------------------------------------------------------ thread
    def _event(self, kind: str, text: str) -> None:
        (log.warning if kind == "drop" else log.info)("camera: %s", text)
        with self._ev_lock:
            self._events.append((kind, text))

    def _open(self):
        import cv2

        src = self.cfg.source
        # network sources: bounded open/read so a dead stream is a drop (and stop() returns)
        timeouts = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
            int(OPEN_TIMEOUT_S * 1000),
            cv2.CAP_PROP_READ_TIMEOUT_MSEC,
            int(max(0.2, self.cfg.stall_timeout_s) * 1000),
        ]
        if self.kind == "device":
            cap = cv2.VideoCapture(int(src) if src.isdigit() else src)
        elif self.kind == "sdp":
            os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = SDP_OPTIONS
            cap = cv2.VideoCapture(str(Path(src).expanduser()), cv2.CAP_FFMPEG, timeouts)
        elif self.kind == "url":
            cap = cv2.VideoCapture(src, cv2.CAP_FFMPEG, timeouts)
        else:
            cap = cv2.VideoCapture(str(Path(src).expanduser()), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            cap.release()
            return None
        if self.kind == "device":
            if self.cfg.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.cfg.width)
            if self.cfg.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.cfg.height)
            if self.cfg.fps:
                cap.set(cv2.CAP_PROP_FPS, self.cfg.fps)
        return cap

    def _put(self, frame: CapturedFrame) -> None:
        if not self.realtime:
            put_while(self._q, frame, lambda: not self._stop.is_set())
            return
        while True:
            try:
                self._q.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:
            self._error = exc
        finally:
            self._finished.set()

    def _no_first_frame(self, started: float) -> None:
        """A live source that never gave a frame since the start is unusable: say so and stop."""
        limit = self.cfg.first_frame_timeout_s
        if limit > 0 and self.captured == 0 and self.clock() - started >= limit:
            raise RetryableError(
                f"[camera].source = {self.cfg.source!r}: no frame within {limit:g} s of the "
                "start (is the camera connected and streaming? [camera] first_frame_timeout_s)"
            )

    def _down(self, down_since: float | None, text: str) -> float:
        """The source is not delivering: one drop notice per outage; returns since when."""
        if down_since is None:
            self._event("drop", text)
            return self.clock()
        return down_since

    def _loop(self) -> None:
        import cv2

        backoff = self.cfg.reconnect_min_s
        index = 0
        down_since: float | None = None  # None: delivering (or not started yet)
        t_origin = started = self.clock()
        pts_offset = 0.0
        while not self._stop.is_set():
            cap = self._open()
            if cap is None:
                if self.kind == "file":
                    raise UserError(f"[camera].source = {self.cfg.source!r}: cannot be opened as a video")
                self._no_first_frame(started)
                down_since = self._down(down_since, f"cannot open {self.cfg.source}; retrying")
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.cfg.reconnect_max_s)
                continue
            fps = cap.get(cv2.CAP_PROP_FPS) or self.cfg.fps or 30.0
            self.fps = fps
            file_start = self.clock()
            last_pts = -1.0
            pass_frames = 0
            try:
                while not self._stop.is_set():
                    ok, bgr = cap.read()
                    if not ok or bgr is None:
                        break
                    if down_since is not None:  # back only when a frame arrives
                        self._event("back", f"{self.cfg.source} is back after {self.clock() - down_since:.1f} s")
                        down_since = None
                    backoff = self.cfg.reconnect_min_s
                    pass_frames += 1
                    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                    if self.size is None:
                        self.size = (rgb.shape[1], rgb.shape[0])
                    if self.kind == "file":
                        pts = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                        if pts <= last_pts:
                            pts = last_pts + 1.0 / fps
                        last_pts = pts
                        if self.realtime:
                            delay = file_start + pts - self.clock()
                            if delay > 0:
                                self._stop.wait(delay)
                            t = self.clock()
                        else:
                            t = t_origin + pts_offset + pts
                    else:
                        t = self.clock()
                    self._put(CapturedFrame(index, t, rgb))
                    index += 1
                    self.captured += 1
            finally:
                cap.release()
            if self._stop.is_set():
                return
            if self.kind == "file":
                if pass_frames == 0:  # opens, but nothing decodes (and a loop would spin)
                    raise UserError(
                        f"[camera].source = {self.cfg.source!r}: no frame could be decoded "
                        "(not a video, or a damaged one)"
                    )
                if not self.cfg.loop:
                    log.info("camera: end of %s after %d frames", self.cfg.source, index)
                    return
                pts_offset += last_pts + 1.0 / fps
                continue
            self._no_first_frame(started)
            down_since = self._down(down_since, f"{self.cfg.source} is not delivering frames; reconnecting")
            self._stop.wait(backoff)
            backoff = min(backoff * 2, self.cfg.reconnect_max_s)
