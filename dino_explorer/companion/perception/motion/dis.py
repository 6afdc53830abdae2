"""OpenCV DIS optical flow as the ego-motion cue (default motion estimator)."""

from __future__ import annotations

import cv2
import numpy as np

from dino_explorer.companion.perception.base import global_motion

PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class DisMotion:
    """``m_t`` from DIS flow computed on grey frames resized to ``width`` (aspect kept)."""

    name = "dis"

    def __init__(self, preset: str = "fast", width: int = 320) -> None:
        if preset not in PRESETS:
            raise ValueError(f"DIS preset {preset!r} unknown; choose one of {', '.join(PRESETS)}")
        self.preset = preset
        self.width = width
        self._dis = cv2.DISOpticalFlow.create(PRESETS[preset])
        # (rgb, grey) of the last ``curr`` frame: the next call's ``prev`` is normally that very
        # array, so each frame is converted once (identity check; frames are never mutated)
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def _grey(self, rgb: np.ndarray) -> np.ndarray:
        h, w = rgb.shape[:2]
        height = max(8, int(round(h * self.width / w)))
        small = cv2.resize(rgb, (self.width, height), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)

    def flow(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        last = self._last
        g_prev = last[1] if last is not None and last[0] is prev_rgb else self._grey(prev_rgb)
        g_curr = self._grey(curr_rgb)
        self._last = (curr_rgb, g_curr)
        # None: OpenCV allocates the flow; its stubs type the argument as a required array
        return self._dis.calc(g_prev, g_curr, None)  # type: ignore[call-overload]

    def estimate(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        return global_motion(self.flow(prev_rgb, curr_rgb))
