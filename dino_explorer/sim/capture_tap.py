"""A tap between the daemon's camera and the daemon: rebases frame times, records what it passed.

:class:`CaptureTap` wraps any :class:`dino_explorer.companion.camera.FrameSource` (normally the daemon's own
:class:`~dino_explorer.companion.camera.Camera` on the simulator's SDP) and hands the daemon the same frames
with times measured from the first frame (``rebase``; so that the daemon's analysis-rate slots start where a
replay of the recording starts). With ``record`` it also writes every frame handed over,
losslessly (PNG in QuickTime, microsecond time base), so ``run_replay`` on the recording sees
exactly what the daemon saw, at the same times.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from fractions import Fraction
from pathlib import Path
from typing import Any

import av

from dino_explorer.companion.camera import CapturedFrame, FrameSource

log = logging.getLogger(__name__)

TIME_BASE = Fraction(1, 1_000_000)


class CaptureTap:
    def __init__(
        self, inner: FrameSource, record: Path | None = None, rebase: bool = True, no_skip: bool = False
    ) -> None:
        self.inner = inner
        self.rebase = rebase
        # the daemon skips analysis frames while its engine is behind a real-time source; with
        # no_skip the tap reports a non-real-time source, so every analysis frame is analysed
        # (the video path then waits, and the camera queue must absorb it)
        self.no_skip = no_skip
        self.record_path = Path(record) if record else None
        self.first_t: float | None = None  # the inner source's time of the first frame
        self.first_index: int | None = None
        self.frames = 0
        self._out: Any = None
        self._stream: Any = None
        self._last_pts = -1

    @property
    def fps(self) -> float:
        return self.inner.fps

    @property
    def realtime(self) -> bool:
        return False if self.no_skip else self.inner.realtime

    @property
    def offset(self) -> float:
        """What is subtracted from the inner source's times (its first frame's time when rebasing)."""
        return self.first_t if (self.rebase and self.first_t is not None) else 0.0

    def start(self) -> None:
        self.inner.start()

    def get(self, timeout_s: float) -> CapturedFrame | None:
        f = self.inner.get(timeout_s)
        if f is None:
            return None
        if self.first_t is None:
            self.first_t, self.first_index = f.t_s, f.index
        out = replace(f, t_s=f.t_s - self.offset)
        if self.record_path is not None:
            self._record(out)
        self.frames += 1
        return out

    def check(self) -> None:
        self.inner.check()

    @property
    def finished(self) -> bool:
        return self.inner.finished

    def events(self) -> list[tuple[str, str]]:
        return self.inner.events()

    def end_of_stream(self, timeout_s: float = 5.0) -> None:
        """Stop the inner camera now: the daemon then finishes its analysis and stops by itself."""
        self.inner.stop(timeout_s)

    def stop(self, timeout_s: float = 2.0) -> None:
        self.inner.stop(timeout_s)
        self.close_recording()

    def _record(self, f: CapturedFrame) -> None:
        h, w = f.rgb.shape[:2]
        if self._out is None:
            assert self.record_path is not None
            self.record_path.parent.mkdir(parents=True, exist_ok=True)
            self._out = av.open(str(self.record_path), "w", format="mov")
            self._stream = self._out.add_stream("png", rate=30)
            self._stream.width, self._stream.height = w, h
            self._stream.pix_fmt = "rgb24"
            self._stream.time_base = TIME_BASE
            self._stream.codec_context.time_base = TIME_BASE
        pts = max(int(round(f.t_s * 1e6)), self._last_pts + 1)
        self._last_pts = pts
        frame = av.VideoFrame.from_ndarray(f.rgb, format="rgb24")
        frame.pts, frame.time_base = pts, TIME_BASE
        for p in self._stream.encode(frame):
            self._out.mux(p)

    def close_recording(self) -> None:
        if self._out is not None:
            for p in self._stream.encode(None):
                self._out.mux(p)
            self._out.close()
            self._out = None
            log.info("recorded %d captured frames to %s", self.frames, self.record_path)
