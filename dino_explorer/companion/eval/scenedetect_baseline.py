"""PySceneDetect as a baseline: cut times of its AdaptiveDetector / ContentDetector as triggers.

The video is decoded once (``scenedetect.open_video``) and every frame, downscaled the way
``SceneManager`` does by default (``compute_downscale_factor``), is fed to one detector object
per (detector, threshold) through the detectors' public ``process_frame`` / ``post_process``
interface, so a threshold sweep costs one decode. A cut at frame ``k`` becomes a trigger at
the cut's time in seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.baselines import Policy

log = logging.getLogger(__name__)

DEFAULT_THRESHOLDS: dict[str, tuple[float, ...]] = {
    "adaptive": (1.5, 2.0, 3.0, 4.0, 6.0, 9.0),  # adaptive_threshold (library default 3.0)
    "content": (8.0, 12.0, 18.0, 27.0, 40.0, 60.0),  # threshold (library default 27.0)
}
DEFAULT_SETTING: dict[str, float] = {"adaptive": 3.0, "content": 27.0}


def _detector(method: str, threshold: float, min_scene_len: int):
    import scenedetect

    if method == "adaptive":
        return scenedetect.AdaptiveDetector(adaptive_threshold=threshold, min_scene_len=min_scene_len)
    if method == "content":
        return scenedetect.ContentDetector(threshold=threshold, min_scene_len=min_scene_len)
    raise UserError(f"unknown PySceneDetect detector {method!r} (valid: adaptive, content)")


def scenedetect_policies(
    video: Path, thresholds: Mapping[str, Sequence[float]] | None = None, min_scene_len: int = 15
) -> dict[Policy, list[float]]:
    """Cut times (s) for every detector and threshold, from one decode of ``video``."""
    try:
        import scenedetect
        from scenedetect.scene_manager import compute_downscale_factor
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise UserError(
            f"the PySceneDetect baseline needs the 'scenedetect' package ({exc}); install the 'eval' extra"
        ) from None
    grid = DEFAULT_THRESHOLDS if thresholds is None else thresholds
    policies = [Policy(m, float(t)) for m, ts in grid.items() for t in ts]
    detectors = [_detector(p.method, p.value, min_scene_len) for p in policies]
    try:
        stream = scenedetect.open_video(str(video))
    except Exception as exc:  # scenedetect raises several types for unreadable files
        raise UserError(f"video {video}: PySceneDetect cannot open it ({exc})") from None
    factor = compute_downscale_factor(stream.frame_size[0])
    cuts: list[list] = [[] for _ in detectors]
    n = 0
    while True:
        frame = stream.read()
        if frame is False:
            break
        if factor > 1.0:
            h, w = frame.shape[:2]
            frame = cv2.resize(
                frame, (max(1, round(w / factor)), max(1, round(h / factor))), interpolation=cv2.INTER_LINEAR
            )  # SceneManager default
        position = stream.position
        for k, det in enumerate(detectors):
            cuts[k] += det.process_frame(position, frame)
        n += 1
    for k, det in enumerate(detectors):
        cuts[k] += det.post_process(stream.position)
    log.info("scenedetect %s: %d frames, downscale %.1f", video, n, factor)
    return {p: sorted({float(c.seconds) for c in cs}) for p, cs in zip(policies, cuts, strict=True)}
