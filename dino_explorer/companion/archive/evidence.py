"""What the review page shows of each trigger: a thumbnail with the changed region marked, a clip.

The region is the region score's own measure (``dino_explorer.companion.surprise.region``) at the trigger: the
encoder's patch grid of the trigger's analysis frame and of the one a step before are averaged
onto the ``[surprise] region_rows × region_cols`` grid and the region whose hybrid change is
largest is marked. The live score also divides each region's change by that region's running
median; the replay does not store those medians, so the mark is the raw largest change. A
trigger on the first sample (no frame before it) marks the whole frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dino_explorer.companion.eval.review import write_clips
from dino_explorer.companion.perception.base import Encoder
from dino_explorer.companion.surprise.region import RegionParams, hybrid_rows, region_means
from dino_explorer.companion.video import iter_analysis_frames

THUMB_WIDTH = 320


@dataclass(frozen=True)
class Region:
    """Grid cell ``(row, col)`` and its pixel box ``[x0, x1) × [y0, y1)`` in the video frame;
    ``row = col = -1`` for the whole frame."""

    row: int
    col: int
    x0: int
    y0: int
    x1: int
    y1: int
    change: float

    def to_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


def _bounds(n: int, parts: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of each part of ``np.array_split(range(n), parts)`` (what region_means uses)."""
    return [(int(a[0]), int(a[-1]) + 1) for a in np.array_split(np.arange(n), parts)]


def region_boxes(
    grid_hw: tuple[int, int], params: RegionParams, frame_hw: tuple[int, int]
) -> list[tuple[int, int, int, int]]:
    """Pixel box ``(x0, y0, x1, y1)`` of each region, in ``region_means``' order (row-major)."""
    gh, gw = grid_hw
    fh, fw = frame_hw
    out = []
    for r0, r1 in _bounds(gh, min(params.rows, gh)):
        for c0, c1 in _bounds(gw, min(params.cols, gw)):
            out.append((c0 * fw // gw, r0 * fh // gh, c1 * fw // gw, r1 * fh // gh))
    return out


def changed_region(
    before: np.ndarray | None, after: np.ndarray, params: RegionParams, frame_hw: tuple[int, int]
) -> Region:
    """The region of largest hybrid change between two ``(H', W', D)`` patch grids."""
    fh, fw = frame_hw
    if before is None:
        return Region(-1, -1, 0, 0, fw, fh, float("nan"))
    a, b = region_means(after, params.rows, params.cols), region_means(before, params.rows, params.cols)
    err = hybrid_rows(a, b, params.lam)
    k = int(np.argmax(err))
    boxes = region_boxes(after.shape[:2], params, frame_hw)
    ncols = min(params.cols, after.shape[1])
    x0, y0, x1, y1 = boxes[k]
    return Region(k // ncols, k % ncols, x0, y0, x1, y1, float(err[k]))


def analysis_frames(video: Path, rate_hz: float, wanted: set[int]) -> dict[int, np.ndarray]:
    """The replay's analysis frames (same rate gate) at the sample indices in ``wanted``."""
    out: dict[int, np.ndarray] = {}
    if not wanted:
        return out
    last = max(wanted)
    for k, (_i, _t, rgb) in enumerate(iter_analysis_frames(video, rate_hz)):
        if k in wanted:
            out[k] = rgb
        if k >= last:
            break
    return out


def write_thumbnail(path: Path, rgb: np.ndarray, region: Region) -> Path:
    scale = min(1.0, THUMB_WIDTH / rgb.shape[1])
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if scale < 1.0:
        bgr = cv2.resize(bgr, (round(rgb.shape[1] * scale), round(rgb.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    x0, y0 = round(region.x0 * scale), round(region.y0 * scale)
    x1, y1 = round(region.x1 * scale) - 1, round(region.y1 * scale) - 1
    cv2.rectangle(bgr, (x0, y0), (x1, y1), (0, 0, 255), max(1, round(2 * scale * rgb.shape[1] / THUMB_WIDTH)))
    if not cv2.imwrite(str(path), bgr):
        raise OSError(f"{path}: the thumbnail could not be written")
    return path


def trigger_evidence(
    video: Path,
    rate_hz: float,
    indices: Sequence[int],
    times: Sequence[float],
    encoder: Encoder,
    params: RegionParams,
    out_dir: Path,
    clip_window_s: float,
) -> list[dict[str, object]]:
    """Per trigger (sample index, time): ``thumbnail``, ``clip`` (paths relative to ``out_dir``)
    and ``region``; writes ``out_dir/thumbs/`` and ``out_dir/clips/``."""
    frames = analysis_frames(video, rate_hz, {j for i in indices for j in (i - 1, i) if j >= 0})
    (out_dir / "thumbs").mkdir(parents=True, exist_ok=True)
    (out_dir / "clips").mkdir(parents=True, exist_ok=True)
    patches: dict[int, np.ndarray] = {}

    def grid(k: int) -> np.ndarray | None:
        if k not in frames:
            return None
        if k not in patches:
            patches[k] = encoder.encode(frames[k]).patches
        return patches[k]

    out: list[dict[str, object]] = []
    windows = []
    for n, (idx, t) in enumerate(zip(indices, times, strict=True)):
        rgb = frames.get(idx)
        if rgb is None:  # the decode this time stopped before the replay's did: no picture, still a row
            out.append({"thumbnail": None, "clip": None, "region": None})
            continue
        after = grid(idx)
        assert after is not None
        region = changed_region(grid(idx - 1), after, params, rgb.shape[:2])
        stem = f"trigger_{n:03d}_{t:09.2f}s"
        write_thumbnail(out_dir / "thumbs" / f"{stem}.jpg", rgb, region)
        windows.append((t - clip_window_s, t + clip_window_s, out_dir / "clips" / f"{stem}.mp4"))
        out.append({"thumbnail": f"thumbs/{stem}.jpg", "clip": f"clips/{stem}.mp4", "region": region.to_dict()})
    write_clips(video, windows)
    return out
