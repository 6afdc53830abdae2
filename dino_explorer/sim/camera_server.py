"""The simulated camera: frames of the dive served in real time as RTP/H.264 with an SDP file.

A producer thread renders (or decodes) frames in order into a bounded queue; the sender thread
sends frame ``i`` at wall time ``t0 + i / fps`` with presentation time ``i / fps`` through
:class:`dino_explorer.companion.uplink.rtp.RtpH264Sender`. A producer slower than real time makes frames late
(counted, never skipped). Worker exceptions are re-raised by :meth:`CameraServer.check`.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from dino_explorer.companion.uplink.rtp import RtpH264Sender
from dino_explorer.companion.video import iter_frames, probe

log = logging.getLogger(__name__)

LATE_S = 0.05  # a frame sent more than this after its due time counts as late


class FrameSource(Protocol):
    """Frames of one dive, in order."""

    fps: float
    n_frames: int
    width: int
    height: int

    def frames(self) -> Iterator[np.ndarray]:
        """Yield the RGB uint8 frames 0 .. n_frames - 1."""
        ...


class WorldSource:
    """Render the synthetic world frame by frame."""

    def __init__(self, world: object) -> None:
        self.world = world
        self.fps = float(world.fps)  # type: ignore[attr-defined]
        self.n_frames = int(world.n_frames)  # type: ignore[attr-defined]
        first = world.render(0)  # type: ignore[attr-defined]
        self.height, self.width = int(first.shape[0]), int(first.shape[1])

    def frames(self) -> Iterator[np.ndarray]:
        for i in range(self.n_frames):
            yield self.world.render(i)  # type: ignore[attr-defined]


class VideoFileSource:
    """Decode a pre-rendered dive (the MP4 that ``sim world`` wrote)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        info = probe(self.path)
        self.fps = info.fps or 30.0
        self.width, self.height = info.width, info.height
        self.n_frames = info.n_frames or int(round(info.duration_s * self.fps))

    def frames(self) -> Iterator[np.ndarray]:
        for _i, _t, rgb in iter_frames(self.path):
            yield rgb


@dataclass
class CameraStats:
    frames_sent: int = 0
    frames_late: int = 0
    max_late_s: float = 0.0
    finished: bool = False


class CameraServer:
    def __init__(
        self,
        source: FrameSource,
        host: str,
        port: int,
        sdp_path: Path | None,
        bitrate: int = 4_000_000,
        prefill: int = 15,
    ) -> None:
        self.source = source
        self.host, self.port, self.sdp_path = host, port, sdp_path
        self.bitrate = bitrate
        self._q: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=max(2, int(source.fps)))
        # never more than the queue holds: below 15 FPS wait_prefilled() would wait its 30 s out
        self.prefill = max(1, min(prefill, source.n_frames, self._q.maxsize))
        self.stats = CameraStats()
        self.t0: float | None = None
        self._stop = threading.Event()
        self._go = threading.Event()
        self._errors: list[BaseException] = []
        self._sender = RtpH264Sender(
            host, port, source.width, source.height, source.fps, bitrate=bitrate, sdp_path=sdp_path
        )
        self._threads = [
            threading.Thread(target=self._guard, args=(self._produce,), name="sim-camera-render", daemon=True),
            threading.Thread(target=self._guard, args=(self._send,), name="sim-camera-send", daemon=True),
        ]

    def sdp(self) -> str:
        return self._sender.sdp()

    # ------------------------------------------------------------------ lifecycle

    def start_workers(self) -> None:
        """Start rendering ahead (bounded); nothing is sent before :meth:`go`."""
        for t in self._threads:
            t.start()

    def wait_prefilled(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self._q.qsize() < self.prefill and time.monotonic() < deadline and not self._errors:
            time.sleep(0.01)
        self.check()

    def go(self, t0: float) -> None:
        """Send frame ``i`` at ``t0 + i / fps`` (``time.monotonic`` clock)."""
        self.t0 = t0
        self._go.set()

    def check(self) -> None:
        if self._errors:
            raise self._errors[0]

    @property
    def finished(self) -> bool:
        return self.stats.finished

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._go.set()
        try:
            while True:
                self._q.get_nowait()
        except queue.Empty:
            pass
        for t in self._threads:
            if t.ident is not None:
                t.join(timeout_s)
        self._sender.close()

    # ------------------------------------------------------------------ workers

    def _guard(self, fn: object) -> None:
        try:
            fn()  # type: ignore[operator]
        except BaseException as exc:  # re-raised in the owner's thread by check()
            log.exception("camera worker failed")
            self._errors.append(exc)
            self._stop.set()

    def _produce(self) -> None:
        for frame in self.source.frames():
            while not self._stop.is_set():
                try:
                    self._q.put(frame, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if self._stop.is_set():
                return
        while not self._stop.is_set():
            try:
                self._q.put(None, timeout=0.1)
                return
            except queue.Full:
                continue

    def _send(self) -> None:
        self._go.wait()
        fps = self.source.fps
        i = 0
        while not self._stop.is_set():
            try:
                frame = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            if frame is None:
                break
            assert self.t0 is not None
            due = self.t0 + i / fps
            delay = due - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            late = time.monotonic() - due
            if late > LATE_S:
                self.stats.frames_late += 1
                self.stats.max_late_s = max(self.stats.max_late_s, late)
            self._sender.send(frame, i / fps)
            self.stats.frames_sent += 1
            i += 1
        self.stats.finished = True
        if self.stats.frames_late:
            log.warning(
                "camera: %d of %d frames were late (worst %.3f s): the renderer is slower "
                "than real time on this machine",
                self.stats.frames_late,
                i,
                self.stats.max_late_s,
            )
