"""Replay a recorded video through the pipeline: the configured detector and the baselines named.

``run_replay(video, out, cfg, baselines=("naive", "direct", "paper"))`` (``dino-explorer replay
--baselines naive,direct,paper``) runs the configured detector (variant ``comp``) and each
baseline beside it; only the stages those read run. Writes into ``out_dir``: ``signals.csv`` (the
columns of :mod:`dino_explorer.companion.signal_columns`; NaN where no detector of this replay computes a value),
``latents.npy`` (the ``z_t`` sequence), ``triggers.json`` (per variant, batch extractor over the
whole signal — identical to the streaming one), ``regions.npy`` where the region score runs (its
region means and the flow-warped previous grid's, per step, for offline region scores) and
``surprise.png``. Frames are decoded on the
calling thread while the daemon's :class:`~dino_explorer.companion.analysis_worker.AnalysisWorker` runs the
engine (encoder one frame ahead).
"""

from __future__ import annotations

import csv
import json
import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dino_explorer.companion.analysis_worker import AnalysisWorker
from dino_explorer.companion.config import Config
from dino_explorer.companion.engine import Engine, StepResult
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.perception.base import Encoder, MotionEstimator, global_motion
from dino_explorer.companion.signal_columns import AFFINE_COLUMNS, RAW_COLUMNS, SIGNAL_COLUMNS, variant_column
from dino_explorer.companion.surprise.extractor import ExtractorParams, Trigger, extract
from dino_explorer.companion.tomlconfig import override
from dino_explorer.companion.video import VideoInfo, iter_analysis_frames, probe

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
    signals: Mapping[str, np.ndarray], rate_hz: float, params: Mapping[str, ExtractorParams]
) -> dict[str, list[Trigger]]:
    """Triggers of every variant in ``params`` (variant -> its detector's extractor parameters),
    each through the batch extractor on its column of ``signals``."""
    return {v: extract(signals[variant_column(v)], rate_hz, p, times=signals["t_s"]) for v, p in params.items()}


def signal_row(r: StepResult, frame_index: int) -> dict[str, float]:
    """One ``signals.csv`` row of a step, by column name (NaN: a stage this replay did not run)."""
    row = {
        "t_s": r.t_s,
        "frame_index": float(frame_index),
        "s_comp": r.score,
        "s_naive": r.s_naive,
        "s_direct": r.s_direct,
        "m_x": float(r.m[0]),
        "m_y": float(r.m[1]),
        "smooth_comp": r.smoothed,
        "thr_comp": r.threshold,
    }
    row.update({RAW_COLUMNS[k]: v for k, v in r.raw.as_dict().items()})
    row.update({c: float(a) for c, a in zip(AFFINE_COLUMNS, r.affine, strict=True)})
    row.update({variant_column(b): v for b, v in r.baselines.items()})
    return row


def replay_columns(baselines: Sequence[str]) -> tuple[str, ...]:
    """:data:`SIGNAL_COLUMNS`, then ``s_<name>`` of each baseline that has no column there."""
    extra = tuple(c for c in (variant_column(b) for b in baselines) if c not in SIGNAL_COLUMNS)
    return SIGNAL_COLUMNS + extra


def run_replay(
    video: Path | str,
    out_dir: Path | str,
    config: Config,
    progress: bool = True,
    baselines: Sequence[str] = (),
) -> ReplayResult:
    """Replay ``video`` with ``config``'s detector and the ``baselines`` named beside it."""
    video, out_dir = Path(video), Path(out_dir)
    engine = Engine.from_config(config, baselines=baselines)  # model / config errors before any decoding
    return _replay(engine, video, out_dir, config, progress)


@dataclass(frozen=True)
class Steps:
    """What the engine computed over a run of analysis frames: one ``signals.csv`` row per step
    (``arr`` float64 under ``columns``), the latents and the region means (None where the region
    score does not run)."""

    columns: tuple[str, ...]
    arr: np.ndarray
    latents: np.ndarray
    regions: np.ndarray | None


def replay_meta_variants(engine: Engine) -> dict[str, str]:
    """Variant -> detector name, the configured one as ``comp``."""
    return {"comp": engine.detector.name, **{b: b for b in engine.baselines}}


def run_steps(
    engine: Engine, frames: Iterable[tuple[int, float, np.ndarray]], total: int | None, desc: str, progress: bool
) -> Steps:
    """Every frame of ``frames`` (``(frame_index, t_s, rgb)``) through ``engine``: decoded on the
    calling thread, the encoder one frame ahead on its thread, the rest on the analysis thread
    (the daemon's worker, every frame waited for: the same numbers as one thread)."""
    rows: list[dict[str, float]] = []
    latents: list[np.ndarray] = []
    regions: list[np.ndarray | None] = []
    frame_of_step: list[int] = []

    def take() -> None:
        for r in worker.results():
            rows.append(signal_row(r, frame_of_step[r.index]))
            latents.append(r.z)
            regions.append(r.regions)
        worker.check()

    worker = AnalysisWorker(engine, lambda _t: None, block=True, overlap=True)
    worker.start()
    try:
        with tqdm(total=total, unit="frame", desc=desc, disable=not progress, leave=False) as bar:
            done = 0
            for i, t, rgb in frames:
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
    columns = replay_columns(tuple(engine.baselines))
    arr = np.asarray([[row[c] for c in columns] for row in rows], dtype=np.float64).reshape(len(rows), len(columns))
    stacked = np.stack(latents) if latents else np.zeros((0, engine.encoder.dim), np.float32)
    held = [r for r in regions if r is not None]
    return Steps(columns, arr, stacked, np.stack(held) if held and len(held) == len(regions) else None)


def _replay(engine: Engine, video: Path, out_dir: Path, config: Config, progress: bool) -> ReplayResult:
    rate = config.analysis.rate_hz
    info = probe(video)
    variants = replay_meta_variants(engine)
    log.info(
        "replay %s: encoder=%s motion=%s rate=%.2f Hz detectors %s",
        video,
        engine.encoder.name,
        engine.motion.name,
        rate,
        ", ".join(f"{v}={n}" for v, n in variants.items()),
    )
    steps = run_steps(engine, iter_analysis_frames(video, rate), info.n_frames or None, video.name, progress)
    return write_replay(engine, video, info, rate, steps, out_dir)


def write_replay(
    engine: Engine, video: Path, info: VideoInfo, rate: float, steps: Steps, out_dir: Path
) -> ReplayResult:
    """The replay's files from ``steps`` (those of one pass, or a chunked run's merged rows)."""
    if not len(steps.arr):
        raise UserError(f"video {video}: no frames decoded")
    variants = replay_meta_variants(engine)
    out_dir.mkdir(parents=True, exist_ok=True)
    columns, arr = steps.columns, steps.arr
    signals = {name: arr[:, k] for k, name in enumerate(columns)}
    params = {v: d.extractor for v, d in engine.detectors.items()}
    triggers = triggers_by_variant(signals, rate, params)
    files = {
        "signals": out_dir / "signals.csv",
        "latents": out_dir / "latents.npy",
        "triggers": out_dir / "triggers.json",
        "plot": out_dir / "surprise.png",
    }
    write_signals(files["signals"], arr, columns)
    np.save(files["latents"], steps.latents)
    if steps.regions is not None:  # region means for offline region scores
        files["regions"] = out_dir / "regions.npy"
        np.save(files["regions"], steps.regions)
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
        "params": params["comp"].__dict__,
        "detector": engine.detector.name,
        "encoder": engine.encoder.name,
        "motion": engine.motion.name,
        "variants": {
            v: {"detector": variants[v], "params": params[v].__dict__, "triggers": [tr.to_dict() for tr in trs]}
            for v, trs in triggers.items()
        },
    }
    files["triggers"].write_text(json.dumps(payload, indent=2))
    try:
        from dino_explorer.companion.plot import plot_traces  # matplotlib only when writing
    except UserError as exc:  # the vehicle install has no matplotlib (the plot extra)
        log.info("replay: no %s (%s)", files.pop("plot").name, exc)
    else:
        plot_columns = {v: variant_column(v) for v in variants}
        plot_traces(files["plot"], signals, triggers, title=video.name, columns=plot_columns)
    return ReplayResult(out_dir, info, rate, len(arr), triggers, files)


def write_signals(path: Path, arr: np.ndarray, columns: Sequence[str] = SIGNAL_COLUMNS) -> None:
    """``arr``'s rows under the header ``columns`` (``t_s`` first, ``frame_index`` second)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for row in arr:
            w.writerow([f"{row[0]:.6f}", int(row[1])] + [f"{v:.9g}" for v in row[2:]])


def with_rate(config: Config, rate_hz: float | None) -> Config:
    """``--rate``: ``[analysis] rate_hz`` for this run, checked against that field's bounds."""
    return config if rate_hz is None else override(config, "analysis.rate_hz", rate_hz, "--rate")
