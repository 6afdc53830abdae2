"""RAFT optical flow on ONNX Runtime as the ego-motion cue.

Both frames are resized to the file's ``input_size`` and scaled to ``[-1, 1]`` (``2 x / 255 - 1``,
what torchvision's ``Raft_*_Weights.transforms()`` produce); the file's ``flow`` (1, 2, H, W) is
turned into ``m_t`` with :func:`dino_explorer.companion.perception.base.global_motion`, normalised by that
H and W.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dino_explorer.companion.model_files.onnx_session import (
    CPU_ONLY,
    MotionMeta,
    ProviderSpec,
    Shape,
    load_model,
)
from dino_explorer.companion.perception.base import global_motion
from dino_explorer.companion.perception.encoders.onnx_dinov3 import resize_rgb


def to_raft_input(frame_rgb: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """Frame -> (1, 3, H, W) float32 in [-1, 1]."""
    img = resize_rgb(frame_rgb, *input_size).astype(np.float32) * (2.0 / 255.0) - 1.0
    return np.ascontiguousarray(img.transpose(2, 0, 1)[None])


def expected_io(meta: MotionMeta) -> tuple[dict[str, Shape], dict[str, Shape]]:
    h, w = meta.input_size
    return ({"image1": (1, 3, h, w), "image2": (1, 3, h, w)}, {"flow": (1, 2, h, w)})


class RaftOnnxMotion:
    """``MotionEstimator`` over an exported RAFT file (``dino-explorer export raft``)."""

    name = "raft"

    def __init__(self, path: Path | str, threads: int = 0, providers: Sequence[ProviderSpec] = CPU_ONLY) -> None:
        self.model = load_model(path, MotionMeta, expected_io, threads=threads, providers=providers)
        self.meta: MotionMeta = self.model.meta
        self.path = self.model.path

    def flow(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        """Flow field (H, W, 2) at the file's input size, in pixels of that size."""
        out = self.model.run(
            {
                "image1": to_raft_input(prev_rgb, self.meta.input_size),
                "image2": to_raft_input(curr_rgb, self.meta.input_size),
            }
        )
        return out["flow"][0].transpose(1, 2, 0)

    def estimate(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        return global_motion(self.flow(prev_rgb, curr_rgb))
