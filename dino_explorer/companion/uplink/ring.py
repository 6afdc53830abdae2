"""Ring of raw camera frames: the seconds before a trigger is confirmed, for its clip.

A camera frame is encoded only when it goes up live or into a clip (:mod:`dino_explorer.companion.uplink.video_out`).
The seconds of a clip before its trigger was confirmed were mostly not encoded, so the raw frames
of the last ``capacity_s`` seconds stay here, at most ``max_bytes`` of them, as the encoder's
I420 at the size the clips are encoded at (half the bytes of RGB; the conversion is the one a
frame that goes up needs anyway).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RawFrame:
    index: int
    t_s: float
    yuv: np.ndarray  # I420, (height * 3 // 2, width)


class FrameRing:
    def __init__(self, capacity_s: float, max_bytes: int) -> None:
        self.capacity_s, self.max_bytes = capacity_s, max_bytes
        self._frames: deque[RawFrame] = deque()
        self._bytes = 0

    def add(self, index: int, t_s: float, yuv: np.ndarray) -> None:
        self._frames.append(RawFrame(index, t_s, yuv))
        self._bytes += yuv.nbytes
        while self._frames and (self._frames[0].t_s < t_s - self.capacity_s or self._bytes > self.max_bytes):
            self._bytes -= self._frames.popleft().yuv.nbytes

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def nbytes(self) -> int:
        return self._bytes

    def span(self, lo: float, hi: float) -> list[RawFrame]:
        """The frames with ``lo <= t <= hi`` that the ring still holds, in capture order."""
        return [f for f in self._frames if lo <= f.t_s <= hi]


def seconds_held(max_bytes: int, frame_bytes: int, fps: float) -> float:
    """How many seconds of frames of ``frame_bytes`` at ``fps`` fit in ``max_bytes``."""
    return max_bytes / max(1, frame_bytes) / max(fps, 1e-9)
