"""OpenCV DIS optical flow as the ego-motion cue (default motion estimator)."""

from __future__ import annotations

import cv2
import numpy as np

from companion.perception.base import global_motion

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
        self._dis = cv2.DISOpticalFlow_create(PRESETS[preset])

    def _grey(self, rgb: np.ndarray) -> np.ndarray:
        h, w = rgb.shape[:2]
        height = max(8, int(round(h * self.width / w)))
        small = cv2.resize(rgb, (self.width, height), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)

    def flow(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        return self._dis.calc(self._grey(prev_rgb), self._grey(curr_rgb), None)

    def estimate(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        return global_motion(self.flow(prev_rgb, curr_rgb))
