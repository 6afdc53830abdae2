"""DINOv3 encoder on ONNX Runtime, configured from the exported file's metadata.

Preprocessing (pure function :func:`preprocess`): RGB uint8 frame -> resize to the file's
``input_size`` (``cv2.INTER_AREA`` when shrinking, which approximates the antialiased bilinear
resize DINOv3 was evaluated with; ``INTER_LINEAR`` when enlarging) -> ``/ 255`` -> ImageNet
``(x - mean) / std`` from the metadata -> (1, 3, H, W) float32. The file returns ``pooled``
(the mean of the patch tokens, ``z_t``) and the patch grid ``patches`` (H', W', D).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from dino_explorer.companion.model_files.onnx_session import (
    CPU_ONLY,
    EncoderMeta,
    ProviderSpec,
    Shape,
    load_model,
)
from dino_explorer.companion.perception.base import Encoding


def resize_rgb(frame_rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize an RGB uint8 frame to (height, width); area filter when shrinking."""
    if frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3 or frame_rgb.dtype != np.uint8:
        raise ValueError(f"expected an RGB uint8 frame (H, W, 3), got {frame_rgb.shape} {frame_rgb.dtype}")
    h, w = frame_rgb.shape[:2]
    if (h, w) == (height, width):
        return frame_rgb
    interp = cv2.INTER_AREA if h >= height and w >= width else cv2.INTER_LINEAR
    return cv2.resize(frame_rgb, (width, height), interpolation=interp)


def preprocess(
    frame_rgb: np.ndarray,
    input_size: tuple[int, int],
    mean: tuple[float, float, float],
    std: tuple[float, float, float],
) -> np.ndarray:
    """Frame -> (1, 3, H, W) float32 normalised pixel values."""
    img: np.ndarray = resize_rgb(frame_rgb, *input_size).astype(np.float32) / 255.0
    img = (img - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(img.transpose(2, 0, 1)[None])


def expected_io(meta: EncoderMeta) -> tuple[dict[str, Shape], dict[str, Shape]]:
    h, w = meta.input_size
    gh, gw = meta.grid
    return ({"pixel_values": (None, 3, h, w)}, {"pooled": (None, meta.dim), "patches": (None, gh, gw, meta.dim)})


class OnnxDinoEncoder:
    """``Encoder`` over an exported DINOv3 file (``dino-explorer export dinov3``)."""

    name = "onnx"

    def __init__(self, path: Path | str, threads: int = 0, providers: Sequence[ProviderSpec] = CPU_ONLY) -> None:
        self.model = load_model(path, EncoderMeta, expected_io, threads=threads, providers=providers)
        self.meta: EncoderMeta = self.model.meta
        self.dim = self.meta.dim
        self.path = self.model.path

    def encode(self, frame_rgb: np.ndarray) -> Encoding:
        x = preprocess(frame_rgb, self.meta.input_size, self.meta.mean, self.meta.std)
        out = self.model.run({"pixel_values": x})
        return Encoding(pooled=out["pooled"][0], patches=out["patches"][0])
