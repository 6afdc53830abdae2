"""Ring buffer of encoded frames: every camera frame (the stream's one H.264 encode), last N seconds.

:class:`EncodedRing` keeps the frames of the last ``capacity_s`` seconds and hands out the span
``[lo, hi]`` starting at the keyframe at or before ``lo`` so a clip cut from it decodes.
"""

from __future__ import annotations

from collections import deque

from companion.uplink.h264 import EncodedFrame


class EncodedRing:
    def __init__(self, capacity_s: float) -> None:
        self.capacity_s = capacity_s
        self._frames: deque[EncodedFrame] = deque()

    def add(self, frame: EncodedFrame) -> None:
        self._frames.append(frame)
        while self._frames and self._frames[0].t_s < frame.t_s - self.capacity_s:
            self._frames.popleft()

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def latest_t(self) -> float:
        return self._frames[-1].t_s if self._frames else -float("inf")

    def span(self, lo: float, hi: float) -> list[EncodedFrame]:
        """Frames with ``t <= hi`` from the last keyframe at or before ``lo`` (or the first
        keyframe after it when the ring does not reach back that far)."""
        frames = list(self._frames)
        start = None
        for i, f in enumerate(frames):
            if f.keyframe and (f.t_s <= lo or start is None):
                start = i
            if f.t_s > lo and start is not None:
                break
        if start is None:
            return []
        return [f for f in frames[start:] if f.t_s <= hi]
