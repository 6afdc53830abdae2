"""Stage protocols of the perception front end.

Frames travel through the pipeline as RGB ``uint8`` arrays of shape ``(H, W, 3)``; conversion
from the camera's BGR happens once, at the capture edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Encoding:
    """Output of an encoder for one frame.

    ``pooled`` is the global semantic state ``z_t`` (D,) float32 (the mean over the patch grid);
    ``patches`` is the patch grid ``F_t`` (H', W', D) float32.
    """

    pooled: np.ndarray
    patches: np.ndarray


@runtime_checkable
class Encoder(Protocol):
    """Frozen observation model ``f_phi``: frame -> (z_t, F_t)."""

    name: str
    dim: int

    def encode(self, frame_rgb: np.ndarray) -> Encoding:
        """Encode one RGB uint8 frame (H, W, 3)."""
        ...


@runtime_checkable
class MotionEstimator(Protocol):
    """Ego-motion between two frames as a dense optical-flow field.

    The engine derives ``m_t = [mean v_x / W, mean v_y / H]`` from it (:func:`global_motion`, W
    and H those of the flow image, docs/design.md) and, in the excess mode, its affine part
    (translation, divergence, curl, shear: :func:`dino_explorer.companion.surprise.excess.flow_affine`).
    Implementations also offer ``estimate(prev, curr)`` = ``global_motion(flow(prev, curr))``.
    """

    name: str

    def flow(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        """Return the flow ``(H, W, 2)`` float32 in pixels of the image it was computed on."""
        ...


def global_motion(flow: np.ndarray) -> np.ndarray:
    """Pure function: mean flow of an (H, W, 2) field, normalised by that field's W and H."""
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (H, W, 2), got {flow.shape}")
    h, w = flow.shape[:2]
    mean = flow.reshape(-1, 2).astype(np.float64).mean(axis=0)
    return np.array([mean[0] / w, mean[1] / h], dtype=np.float32)
