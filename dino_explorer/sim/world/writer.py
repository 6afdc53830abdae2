"""Writing a dive to disk: ``dive.mp4`` (H.264 yuv420p via PyAV), ``annotations.json``,
``vehicle_state.csv`` (one row per frame) and ``events.json`` (per-event detail)."""

from __future__ import annotations

import csv
import json
import logging
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import av
import numpy as np
from tqdm import tqdm

from dino_explorer.companion.errors import UserError
from dino_explorer.sim.world.kinematics import POSE_FIELDS

if TYPE_CHECKING:
    from dino_explorer.sim.world.world import World

log = logging.getLogger(__name__)

CSV_COLUMNS: tuple[str, ...] = ("frame_index",) + POSE_FIELDS


def frame_rate(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


def write_video(world: World, path: Path, progress: bool = True, crf: int = 20) -> None:
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264", rate=frame_rate(world.fps))
        stream.width, stream.height, stream.pix_fmt = world.width, world.height, "yuv420p"
        stream.options = {"crf": str(crf), "preset": "veryfast"}
        for i in tqdm(range(world.n_frames), desc="sim world", unit="frame", disable=not progress):
            frame = av.VideoFrame.from_ndarray(world.render(i), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def write_state(world: World, path: Path) -> None:
    cols = world.track.columns()
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for i in range(world.n_frames):
            w.writerow([i] + [f"{float(c[i]):.6f}" for c in cols])


def write_world(world: World, out_dir: Path, progress: bool = True) -> dict[str, Path]:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {out_dir}: {exc}") from exc
    paths = {
        "video": out_dir / "dive.mp4",
        "annotations": out_dir / "annotations.json",
        "vehicle_state": out_dir / "vehicle_state.csv",
        "events": out_dir / "events.json",
    }
    paths["annotations"].write_text(json.dumps(world.annotations(), indent=2) + "\n")
    paths["events"].write_text(json.dumps({"events": world.event_details()}, indent=2) + "\n")
    write_state(world, paths["vehicle_state"])
    try:
        write_video(world, paths["video"], progress)
    finally:
        world.close()
    log.info("wrote %d frames to %s", world.n_frames, paths["video"])
    return paths


def read_state(path: Path) -> dict[str, np.ndarray]:
    """Read a ``vehicle_state.csv`` back into column arrays (for tests and tools)."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name]) for name in data.dtype.names}
