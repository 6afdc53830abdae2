"""The trigger's thumbnail: its frame, small, with the regions that changed marked.

The daemon keeps the last analysis frames, downscaled, by their time (:class:`FrameRing`); when a
trigger is announced (a step or more after its frame) :func:`marked_jpeg` draws the boxes of its
``where`` (dino_explorer/companion/surprise/where.py) on that frame: the strongest region thick, the others
thin, each numbered by rank.
"""

from __future__ import annotations

from collections import OrderedDict

import cv2
import numpy as np

from dino_explorer.companion.surprise.where import Where

WIDTH = 320  # thumbnail width, pixels
FRAMES = 32  # analysis frames kept (6 s at 5 Hz; a trigger is confirmed one step after its frame)
COLOURS = ((0, 64, 255), (0, 200, 255), (0, 255, 128))  # BGR: strongest red, then amber, green


class FrameRing:
    """The last ``FRAMES`` analysis frames, ``WIDTH`` pixels wide, by their time stamp."""

    def __init__(self, size: int = FRAMES, width: int = WIDTH) -> None:
        self.size, self.width = size, width
        self._frames: OrderedDict[float, np.ndarray] = OrderedDict()

    def add(self, t_s: float, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        if w > self.width:
            rgb = cv2.resize(rgb, (self.width, max(1, round(h * self.width / w))), interpolation=cv2.INTER_AREA)
        else:
            rgb = rgb.copy()  # the caller's buffer may be reused
        self._frames[t_s] = rgb
        while len(self._frames) > self.size:
            self._frames.popitem(last=False)

    def get(self, t_s: float) -> np.ndarray | None:
        return self._frames.get(t_s)


def marked_jpeg(rgb: np.ndarray, where: Where | None, quality: int = 80) -> bytes:
    """``rgb`` as a JPEG with the boxes of ``where`` drawn (none drawn when it is None)."""
    img = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    h, w = img.shape[:2]
    if where is not None:
        for rank in reversed(range(len(where.boxes))):  # the strongest drawn last, on top
            x0, y0, x1, y1 = where.boxes[rank]
            p0 = (round(x0 * (w - 1)), round(y0 * (h - 1)))
            p1 = (round(x1 * (w - 1)), round(y1 * (h - 1)))
            colour = COLOURS[min(rank, len(COLOURS) - 1)]
            cv2.rectangle(img, p0, p1, colour, 3 if rank == 0 else 1)
            cv2.putText(img, str(rank + 1), (p0[0] + 4, p0[1] + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
