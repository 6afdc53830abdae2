"""Shared fixtures: small generated videos (never checked in)."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest

import dino_explorer.companion.mavlink  # noqa: F401  (sets MAVLINK20 before any test module loads pymavlink)


def write_video(path: Path, frames: np.ndarray | list[np.ndarray], fps: int = 30) -> Path:
    """Encode RGB uint8 frames to H.264 MP4 with PyAV."""
    frames = list(frames)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.options = {"preset": "ultrafast", "crf": "18"}
        for f in frames:
            for pkt in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


def textured(seed: int, h: int, w: int, tint: tuple[float, float, float]) -> np.ndarray:
    """A smooth random texture with a colour tint, larger than the view so it can pan."""
    rng = np.random.default_rng(seed)
    base = rng.random((h // 8 + 2, w // 8 + 2)).astype(np.float32)
    import cv2

    big = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    img = np.clip(big[..., None] * np.array(tint, np.float32) * 255, 0, 255)
    return img.astype(np.uint8)


def scene_change_frames(n: int = 300, change_at: int = 240, h: int = 90, w: int = 160) -> list[np.ndarray]:
    """Slowly panning scene A, then an abrupt cut to a different-looking scene B."""
    a = textured(1, h, w + n, (0.3, 0.6, 0.8))
    b = textured(2, h, w + n, (0.9, 0.5, 0.2))
    out = []
    for i in range(n):
        src = a if i < change_at else b
        out.append(np.ascontiguousarray(src[:, i // 3 : i // 3 + w]))
    return out


@pytest.fixture(scope="session")
def scene_change_video(tmp_path_factory) -> Path:
    """10 s at 30 fps, 160x90: a cut at 8.0 s."""
    d = tmp_path_factory.mktemp("vid")
    return write_video(d / "cut.mp4", scene_change_frames())
