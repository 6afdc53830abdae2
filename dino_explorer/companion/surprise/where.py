"""Where in the image a step's change was: the regions that carried the region score.

The region score (:mod:`dino_explorer.companion.surprise.region`) averages the patch grid onto ``rows x cols``
regions and ranks each region's change against that region's own running median. :func:`where_of`
takes those per-region ratios of one step, at the time scale whose score is larger (one-step or
slow: both are ratios to their own medians, so they compare), and keeps the ``top`` strongest
regions with their boxes in image fractions. The patch grid covers the whole frame (every
encoder resizes the whole frame, none crops), so a region's box is its share of the patch rows
and columns, split exactly as :func:`~dino_explorer.companion.surprise.region.region_means` splits them.

:class:`Where` is what an event record carries (``where`` in the event log, docs/operator.md);
:meth:`Where.from_dict` is the reader's check of a hostile or damaged line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

SCALES = ("fast", "slow")
MAX_REGIONS = 64 * 64  # the config's largest grid (dino_explorer/companion/config.py: region_rows/cols <= 64)

Box = tuple[float, float, float, float]  # x0, y0, x1, y1 as fractions of the image width/height


def split_bounds(n: int, parts: int) -> list[tuple[int, int]]:
    """``[start, end)`` of each of ``min(parts, n)`` chunks, as ``np.array_split`` cuts ``n`` items."""
    k = min(parts, n)
    size, extra = divmod(n, k)
    out, start = [], 0
    for i in range(k):
        end = start + size + (1 if i < extra else 0)
        out.append((start, end))
        start = end
    return out


def region_boxes(grid_h: int, grid_w: int, rows: int, cols: int) -> list[Box]:
    """The box of each region of a ``grid_h x grid_w`` patch grid, in the order of ``region_means``."""
    ys, xs = split_bounds(grid_h, rows), split_bounds(grid_w, cols)
    return [(x0 / grid_w, y0 / grid_h, x1 / grid_w, y1 / grid_h) for y0, y1 in ys for x0, x1 in xs]


@dataclass(frozen=True)
class Where:
    rows: int  # the region grid as used (a patch grid smaller than the config's gives fewer)
    cols: int
    scale: str  # "fast" (change over one step) or "slow" (over [surprise.region] slow_s)
    regions: tuple[int, ...]  # region indices (row-major), strongest first
    ratios: tuple[float, ...]  # each one's change over its running median
    boxes: tuple[Box, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "grid": [self.rows, self.cols],
            "scale": self.scale,
            "regions": list(self.regions),
            "ratios": [round(r, 4) for r in self.ratios],
            "boxes": [[round(v, 4) for v in b] for b in self.boxes],
        }

    @classmethod
    def from_dict(cls, d: Any) -> Where:
        """Checked: ``ValueError`` with one line saying what is wrong."""
        if not isinstance(d, dict):
            raise ValueError("where: not an object")
        grid = d.get("grid")
        if not (isinstance(grid, list) and len(grid) == 2 and all(_is_int(v) and 1 <= v <= 64 for v in grid)):
            raise ValueError("where.grid: must be [rows, cols], each 1..64")
        rows, cols = grid
        if d.get("scale") not in SCALES:
            raise ValueError(f"where.scale: must be one of {', '.join(SCALES)}")
        regions, ratios, boxes = d.get("regions"), d.get("ratios"), d.get("boxes")
        if not (isinstance(regions, list) and isinstance(ratios, list) and isinstance(boxes, list)):
            raise ValueError("where: regions, ratios and boxes must be lists")
        if not (len(regions) == len(ratios) == len(boxes) <= rows * cols):
            raise ValueError("where: regions, ratios and boxes differ in length or exceed the grid")
        if not all(_is_int(i) and 0 <= i < rows * cols for i in regions):
            raise ValueError("where.regions: indices must be integers inside the grid")
        if not all(_is_num(r) and r >= 0 for r in ratios):
            raise ValueError("where.ratios: must be finite numbers >= 0")
        for b in boxes:
            ok = isinstance(b, list) and len(b) == 4 and all(_is_num(v) and 0.0 <= v <= 1.0 for v in b)
            if not ok or not (b[0] < b[2] and b[1] < b[3]):
                raise ValueError("where.boxes: each must be [x0, y0, x1, y1] in [0, 1] with x0 < x1, y0 < y1")
        return cls(
            rows,
            cols,
            d["scale"],
            tuple(regions),
            tuple(float(r) for r in ratios),
            tuple((float(b[0]), float(b[1]), float(b[2]), float(b[3])) for b in boxes),
        )


def where_of(
    ratios: tuple[np.ndarray | None, np.ndarray | None], grid_shape: tuple[int, int], rows: int, cols: int, top: int
) -> Where | None:
    """The ``top`` strongest regions of one step from its per-region ratios ``(fast, slow)``
    (None where that scale has no value yet); None when neither has one."""
    best: tuple[float, str, np.ndarray] | None = None
    for scale, r in zip(SCALES, ratios, strict=True):
        if r is None or r.size == 0 or not np.isfinite(r).all():
            continue
        k = min(top, r.size)
        score = float(np.sort(r)[-k:].mean())  # = region_score of these ratios
        if best is None or score > best[0]:
            best = (score, scale, r)
    if best is None:
        return None
    _, scale, r = best
    gh, gw = grid_shape
    eff_rows, eff_cols = min(rows, gh), min(cols, gw)
    if r.size != eff_rows * eff_cols:
        raise ValueError(f"{r.size} region ratios for a {eff_rows} x {eff_cols} region grid")
    boxes = region_boxes(gh, gw, rows, cols)
    order = np.argsort(-r, kind="stable")[: min(top, r.size)]
    return Where(
        eff_rows,
        eff_cols,
        scale,
        tuple(int(i) for i in order),
        tuple(float(r[i]) for i in order),
        tuple(boxes[int(i)] for i in order),
    )


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
