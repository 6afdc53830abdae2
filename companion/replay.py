"""Replay a recorded video through the pipeline: compensated, naive and Direct Δz side by side.

Writes into ``out_dir``: ``signals.csv``, ``latents.npy`` (the ``z_t`` sequence), ``triggers.json``
(per variant, batch extractor over the whole signal — identical to the streaming one) and
``surprise.png``. Frames are decoded on the calling thread while the daemon's
:class:`~companion.analysis_worker.AnalysisWorker` runs the engine (encoder one frame ahead).
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from companion.analysis_worker import AnalysisWorker
from companion.config import Config
from companion.engine import Engine, extractor_params
from companion.errors import UserError
from companion.perception.base import Encoder, MotionEstimator, global_motion
from companion.signals import SIGNAL_COLUMNS, VARIANT_COLUMNS
from companion.surprise.extractor import ExtractorParams, Trigger, extract
from companion.tomlconfig import override
from companion.video import VideoInfo, iter_analysis_frames, probe

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayResult:
    out_dir: Path
    video: VideoInfo
    rate_hz: float
    n_samples: int
    triggers: dict[str, list[Trigger]]
    files: dict[str, Path]


def extract_features(
    video_path: Path | str, encoder: Encoder, motion: MotionEstimator, rate_hz: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s (N,), z (N, D), m (N, 2))`` at the analysis rate; ``m_0 = 0``."""
    ts, zs, ms = [], [], []
    prev = None
    for _i, t, rgb in iter_analysis_frames(video_path, rate_hz):
        zs.append(encoder.encode(rgb).pooled.astype(np.float32))
        ms.append(np.zeros(2, np.float32) if prev is None else global_motion(motion.flow(prev, rgb)))
        ts.append(t)
        prev = rgb
    if not zs:
        raise UserError(f"video {video_path}: no frames decoded")
    return np.asarray(ts), np.stack(zs), np.stack(ms).astype(np.float32)


def triggers_by_variant(
    signals: dict[str, np.ndarray], rate_hz: float, params: ExtractorParams
) -> dict[str, list[Trigger]]:
    """Triggers of every variant whose column is in ``signals`` (the replay leaves ``s_naive`` out
    when ``[predictor] naive = "off"``)."""
    return {
        v: extract(signals[col], rate_hz, params, times=signals["t_s"])
        for v, col in VARIANT_COLUMNS.items()
        if col in signals
    }


def run_replay(video: Path | str, out_dir: Path | str, config: Config, progress: bool = True) -> ReplayResult:
    video, out_dir = Path(video), Path(out_dir)
    engine = Engine.from_config(config)  # model / config errors before any decoding
    return _replay(engine, video, out_dir, config, progress)


def _replay(engine: Engine, video: Path, out_dir: Path, config: Config, progress: bool) -> ReplayResult:
    rate = config.analysis.rate_hz
    info = probe(video)
    log.info("replay %s: encoder=%s motion=%s rate=%.2f Hz", video, engine.encoder.name, engine.motion.name, rate)
    rows: list[tuple[float, ...]] = []
    latents: list[np.ndarray] = []
    frame_of_step: list[int] = []

    def take() -> None:
        for r in worker.results():
            rows.append(
                (
                    r.t_s,
                    frame_of_step[r.index],
                    r.s_comp,
                    r.s_naive,
                    r.s_direct,
                    float(r.m[0]),
                    float(r.m[1]),
                    r.smoothed,
                    r.threshold,
                    *r.raw,
                    *r.affine,
                )
            )
            latents.append(r.z)
        worker.check()

    total = info.n_frames or None
    # decode here, the encoder one frame ahead on its thread, the rest on the analysis thread:
    # the daemon's worker, every frame waited for (block) -- the same numbers as one thread
    worker = AnalysisWorker(engine, lambda _t: None, block=True, overlap=True)
    worker.start()
    try:
        with tqdm(total=total, unit="frame", desc=video.name, disable=not progress, leave=False) as bar:
            done = 0
            for i, t, rgb in iter_analysis_frames(video, rate):
                bar.update(i + 1 - done)
                done = i + 1
                frame_of_step.append(i)
                worker.submit(t, rgb)
                take()
        while not worker.idle:
            worker.drain(1.0)
            take()
    finally:
        worker.stop(10.0)
    take()
    if not rows:
        raise UserError(f"video {video}: no frames decoded")
    out_dir.mkdir(parents=True, exist_ok=True)
    arr = np.asarray(rows, dtype=np.float64)
    signals = {
        name: arr[:, k]
        for k, name in enumerate(SIGNAL_COLUMNS)
        if not (name in ("s_naive", "raw_naive") and engine.naive is None)
    }
    params = extractor_params(config)
    triggers = triggers_by_variant(signals, rate, params)
    files = {
        "signals": out_dir / "signals.csv",
        "latents": out_dir / "latents.npy",
        "triggers": out_dir / "triggers.json",
        "plot": out_dir / "surprise.png",
    }
    write_signals(files["signals"], arr)
    np.save(files["latents"], np.stack(latents))
    duration = info.duration_s or float(arr[-1, 0] + 1.0 / (info.fps or 30.0))
    payload = {
        "video": {
            "path": str(video),
            "fps": info.fps,
            "n_frames": info.n_frames,
            "duration_s": duration,
            "width": info.width,
            "height": info.height,
        },
        "rate_hz": rate,
        "params": params.__dict__,
        "surprise_mode": config.surprise.mode,
        "encoder": engine.encoder.name,
        "motion": engine.motion.name,
        "variants": {v: {"triggers": [tr.to_dict() for tr in trs]} for v, trs in triggers.items()},
    }
    files["triggers"].write_text(json.dumps(payload, indent=2))
    try:
        from companion.plot import plot_traces  # matplotlib only when writing
    except UserError as exc:  # the vehicle install has no matplotlib (the plot extra)
        log.info("replay: no %s (%s)", files.pop("plot").name, exc)
    else:
        plot_traces(files["plot"], signals, triggers, title=video.name)
    return ReplayResult(out_dir, info, rate, len(rows), triggers, files)


def write_signals(path: Path, arr: np.ndarray) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SIGNAL_COLUMNS)
        for row in arr:
            w.writerow([f"{row[0]:.6f}", int(row[1])] + [f"{v:.9g}" for v in row[2:]])


def with_rate(config: Config, rate_hz: float | None) -> Config:
    """``--rate``: ``[analysis] rate_hz`` for this run, checked against that field's bounds."""
    return config if rate_hz is None else override(config, "analysis.rate_hz", rate_hz, "--rate")
