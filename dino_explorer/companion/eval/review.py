"""Review kit for the paper's Phase 2 (model-guided validation).

*Export*: for every trigger that lies outside the Phase 1 intervals of at least one reviewer
(any category; ``tol`` widens the intervals, default 0), write a clip of ``±window_s`` around
it (PyAV, one decode of the video for all clips) and one form row per such reviewer:
``reviewer,trigger_s,verdict,clip`` with ``verdict`` left empty for ``agree`` / ``reject``.

*Import*: read the filled form and merge the verdicts into the annotation file's ``phase2``;
a verdict for the same reviewer and trigger (to the millisecond) replaces the earlier one;
rows with an empty verdict are skipped (and counted).
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import av
import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.annotations import Annotations, Verdict, parse_verdict
from dino_explorer.companion.video import iter_frames, probe

log = logging.getLogger(__name__)

FORM_COLUMNS = ("reviewer", "trigger_s", "verdict", "clip")


@dataclass(frozen=True)
class ReviewItem:
    trigger_s: float
    reviewers: tuple[str, ...]  # reviewers whose Phase 1 intervals do not contain the trigger
    clip: str


@dataclass(frozen=True)
class ReviewExport:
    form: Path
    items: tuple[ReviewItem, ...]


def plan_review(triggers: Sequence[float], ann: Annotations, tol: float = 0.0) -> list[ReviewItem]:
    """Which reviewers must judge which trigger (pure; clip names are assigned here)."""
    items: list[ReviewItem] = []
    for t in sorted(triggers):
        outside = tuple(
            r
            for r in ann.reviewers
            if not any(iv.reviewer == r and iv.start_s - tol <= t <= iv.end_s + tol for iv in ann.phase1)
        )
        if outside:
            items.append(ReviewItem(t, outside, f"trigger_{len(items):03d}_{t:09.2f}s.mp4"))
    return items


def _codec() -> Literal["libx264", "mpeg4"]:  # literal names: PyAV types the stream as video
    return "libx264" if "libx264" in av.codecs_available else "mpeg4"


def write_clips(video: Path, windows: Sequence[tuple[float, float, Path]]) -> None:
    """Encode the frames of ``video`` in each ``[start, end]`` (s) to its path, in one decode."""
    info = probe(video)
    rate = round(info.fps) if info.fps > 0 else 30
    codec = _codec()
    open_: dict[int, tuple[av.container.OutputContainer, av.video.stream.VideoStream]] = {}
    todo = sorted(range(len(windows)), key=lambda k: windows[k][0])
    try:
        for _i, t, rgb in iter_frames(video):
            while todo and windows[todo[0]][0] <= t + 1e-9:
                k = todo.pop(0)
                c = av.open(str(windows[k][2]), "w")
                s = c.add_stream(codec, rate=rate)
                s.width, s.height, s.pix_fmt = rgb.shape[1] // 2 * 2, rgb.shape[0] // 2 * 2, "yuv420p"
                open_[k] = (c, s)
            for k in [k for k in open_ if t > windows[k][1] + 1e-9]:
                _close(*open_.pop(k))
            for c, s in open_.values():
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb[: s.height, : s.width]), format="rgb24")
                for pkt in s.encode(frame):
                    c.mux(pkt)
            if not todo and not open_:
                break
    finally:
        for c, s in open_.values():
            _close(c, s)


def _close(c: av.container.OutputContainer, s: av.video.stream.VideoStream) -> None:
    for pkt in s.encode():
        c.mux(pkt)
    c.close()


def export_review(
    video: Path,
    ann: Annotations,
    triggers: Sequence[float],
    out_dir: Path,
    window_s: float = 3.0,
    tol: float = 0.0,
) -> ReviewExport:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    items = plan_review(triggers, ann, tol)
    write_clips(video, [(it.trigger_s - window_s, it.trigger_s + window_s, out_dir / it.clip) for it in items])
    form = out_dir / "review_form.csv"
    with form.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(FORM_COLUMNS)
        for it in items:
            for r in it.reviewers:
                w.writerow([r, f"{it.trigger_s:.3f}", "", it.clip])
    return ReviewExport(form, tuple(items))


def read_form(path: Path, duration_s: float | None = None) -> tuple[list[Verdict], int]:
    """Verdicts of a filled form and the number of rows left blank."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in FORM_COLUMNS[:3] if c not in header]
            if missing:
                raise UserError(f"{path}: missing column(s) {missing}; header is {header}")
            rows = [{(k or "").strip(): (v or "").strip() for k, v in row.items()} for row in reader]
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    verdicts, blank = [], 0
    for n, row in enumerate(rows, start=2):
        if row["verdict"] == "":
            blank += 1
            continue
        try:
            t = float(row["trigger_s"])
        except ValueError:
            raise UserError(f"{path}: line {n}: trigger_s must be a number, got {row['trigger_s']!r}") from None
        verdicts.append(parse_verdict({**row, "trigger_s": t}, f"{path}: line {n}", duration_s))
    return verdicts, blank


def merge_verdicts(ann: Annotations, verdicts: Sequence[Verdict]) -> Annotations:
    def key(v: Verdict) -> tuple[str, float]:
        return v.reviewer, round(v.trigger_s, 3)

    merged = {key(v): v for v in ann.phase2}
    merged.update({key(v): v for v in verdicts})
    return replace(ann, phase2=tuple(sorted(merged.values(), key=lambda v: key(v)[::-1])))
