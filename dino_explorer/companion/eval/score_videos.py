"""Replay benchmark over a folder of annotated videos.

For every video (in DIR or a subfolder) with ``NAME.annotations.json`` beside it, or a lone
video with ``annotations.json`` in its folder: replay it once (cached under ``OUT/cache`` by the video's sha256 and
the config hash, so signals and latents are reused while both are unchanged), sweep α for the
three surprise variants through the same extractor, sweep Uniform's Δt and PySceneDetect's
thresholds, score every trigger list against the annotations, and pool the counts over all
videos. Writes ``results.json``, ``table.md``, ``table.json`` and ``pareto.png`` to ``OUT``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from dino_explorer.companion.archive.executor import Executor, SerialExecutor
from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.annotations import load_annotations
from dino_explorer.companion.eval.baselines import Policy, uniform_policies
from dino_explorer.companion.eval.inputs import load_latents, load_signals, trigger_signals
from dino_explorer.companion.eval.metrics import BASE_FPS, TOL_S, WINDOW_S, Score, build_reference, pool, score
from dino_explorer.companion.eval.plots import PANELS, plot_pareto
from dino_explorer.companion.eval.report import consensus_summary, markdown_report, operating_points, rows, table_json
from dino_explorer.companion.eval.scenedetect_baseline import DEFAULT_THRESHOLDS, scenedetect_policies
from dino_explorer.companion.eval.sweep import DEFAULT_ALPHAS, fronts, signal_policies
from dino_explorer.companion.signal_columns import VARIANT_COLUMNS
from dino_explorer.companion.surprise.extractor import round_half_up
from dino_explorer.companion.surprise.onset import OnsetParams, channel_series
from dino_explorer.companion.surprise.params import channel_params, extractor_params, onset_params
from dino_explorer.companion.video import probe

log = logging.getLogger(__name__)

CACHE_FORMAT = 2
# what the benchmark's replay runs beside the configured detector: every prediction error the
# scoring may re-score (``trigger_signals``: paper, pooled and region modes, naive, Direct Δz)
REPLAY_BASELINES = ("naive", "direct", "paper", "region")
VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov", ".avi", ".webm", ".m4v")
DEFAULT_PERIODS: tuple[float, ...] = (3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0, 20.0, 30.0, 45.0, 60.0)


@dataclass(frozen=True)
class BenchConfig:
    data_dir: Path
    out_dir: Path
    config: Config = Config()
    alphas: tuple[float, ...] = DEFAULT_ALPHAS
    periods: tuple[float, ...] = DEFAULT_PERIODS
    scenedetect: bool = True
    sd_thresholds: tuple[tuple[str, tuple[float, ...]], ...] = tuple(DEFAULT_THRESHOLDS.items())
    tol_s: float = TOL_S
    base_fps: float = BASE_FPS
    window_s: float = WINDOW_S
    context_s: float = 1.0
    # BSR (and LER's r_low) for a camera at this rate instead of the video's: a dive rendered at
    # the analysis rate stands for a 30 FPS camera's (None: the video's rate)
    camera_fps: float | None = None
    # region channels computed from the replay's regions.npy (dino_explorer.companion.surprise.onset) in place of
    # the stored region score columns (None: the stored columns)
    onset: OnsetParams | None = None
    # the detectors the replay runs beside the configured one; fewer is cheaper (the GRUs are ~70 %
    # of a replay's time), and a variant whose columns a replay lacks is left out of its scores
    baselines: tuple[str, ...] = REPLAY_BASELINES
    progress: bool = True
    replay: Callable[..., Any] | None = field(default=None, compare=False)  # tests may inject
    # where bench_video runs, one call per video (dino_explorer.companion.archive.executor: serial, Ray tasks)
    executor: Executor | None = field(default=None, compare=False)

    @property
    def operating_alpha(self) -> float:
        return self.config.extractor.alpha

    @property
    def sweep_alphas(self) -> tuple[float, ...]:
        return tuple(sorted(set(self.alphas) | {self.operating_alpha}))


@dataclass(frozen=True)
class VideoItem:
    name: str
    video: Path
    annotations: Path


@dataclass(frozen=True)
class VideoResult:
    name: str
    duration_s: float
    camera_fps: float
    scores: dict[Policy, Score]
    # trigger times of the surprise variants at the operating α
    triggers: dict[str, list[float]] = field(default_factory=dict)


def find_videos(data_dir: Path) -> list[VideoItem]:
    """Videos in ``data_dir`` and its immediate subfolders that have annotations beside them:
    ``NAME.annotations.json``, or ``annotations.json`` in a folder holding that one video
    (the simulator's ``dive.mp4`` + ``annotations.json`` layout)."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise UserError(f"bench: {data_dir} is not a directory")
    folders = [data_dir, *sorted(p for p in data_dir.iterdir() if p.is_dir() and p.name != "cache")]
    items = []
    for folder in folders:
        videos = sorted(p for p in folder.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())
        for v in videos:
            own, shared = v.with_name(f"{v.stem}.annotations.json"), folder / "annotations.json"
            name = str(v.relative_to(data_dir).with_suffix("")).replace("/", "_")
            if own.is_file():
                items.append(VideoItem(name, v, own))
            elif shared.is_file() and len(videos) == 1:
                items.append(VideoItem(name, v, shared))
            else:
                log.warning("bench: %s has no %s (nor a lone annotations.json beside it); skipped", v, own.name)
    if not items:
        raise UserError(
            f"bench: no video in {data_dir} (or its subfolders) has NAME.annotations.json "
            "or a lone annotations.json beside it"
        )
    return items


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def config_hash(config: Config) -> str:
    """Hash of what the replay's columns depend on: not the extractor or the [surprise] settings,
    which the benchmark applies to the cached prediction errors (``trigger_signals``) -- except the
    region score's geometry, which shapes the stored ``raw_region*`` columns."""
    d = dataclasses.asdict(config)
    # persist_s shapes no stored column the benchmark reads: it recomputes the region channels
    # from regions.npy (bench_video)
    d["region"] = {k: v for k, v in d.get("surprise", {}).get("region", {}).items() if k != "persist_s"}
    for key in ("source", "extractor", "surprise"):
        d.pop(key, None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def cached_replay(item: VideoItem, bench: BenchConfig, video_sha: str) -> Path:
    """Replay directory for ``item`` (replaying only when video or config changed)."""
    # format 2: the replay also writes regions.npy (the offline region scores read it)
    key: dict[str, Any] = {
        "video_sha256": video_sha,
        "config_sha256": config_hash(bench.config),
        "format": CACHE_FORMAT,
        "baselines": list(bench.baselines),
    }
    d = bench.out_dir / "cache" / f"{item.name}-{video_sha[:12]}-{key['config_sha256'][:12]}"
    key_file = d / "key.json"
    needed = [d / "signals.csv", d / "latents.npy", d / "triggers.json"]
    if key_file.is_file() and json.loads(key_file.read_text()) == key and all(p.is_file() for p in needed):
        log.info("bench %s: replay cache hit (%s)", item.name, d)
        return d
    replay = bench.replay
    if replay is None:
        from dino_explorer.companion.replay import run_replay

        replay = run_replay
    replay(item.video, d, bench.config, progress=bench.progress, baselines=bench.baselines)
    key_file.write_text(json.dumps(key))
    return d


def cached_scenedetect(item: VideoItem, bench: BenchConfig, video_sha: str) -> dict[Policy, list[float]]:
    grid = {m: tuple(ts) for m, ts in bench.sd_thresholds}
    path = bench.out_dir / "cache" / f"{item.name}-{video_sha[:12]}-scenedetect.json"
    if path.is_file():
        doc = json.loads(path.read_text())
        if doc.get("grid") == {m: list(ts) for m, ts in grid.items()}:
            return {Policy(m, float(v)): ts for m, v, ts in doc["cuts"]}
    cuts = scenedetect_policies(item.video, grid)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"grid": grid, "cuts": [[p.method, p.value, ts] for p, ts in cuts.items()]}))
    return cuts


def bench_video(item: VideoItem, bench: BenchConfig) -> VideoResult:
    info = probe(item.video)
    video_fps = info.fps if info.fps > 0 else 30.0
    duration = info.n_frames / video_fps if info.n_frames > 0 else info.duration_s
    fps = bench.camera_fps or video_fps
    ann = load_annotations(item.annotations, duration)
    sha = file_sha256(item.video)
    d = cached_replay(item, bench, sha)
    rate = float(json.loads((d / "triggers.json").read_text())["rate_hz"])
    channels = None
    onset = bench.onset if bench.onset is not None else onset_params(bench.config)
    if bench.config.surprise.detector == "region" and (onset is not None or (d / "regions.npy").is_file()):
        # the region channels recomputed from the stored region means, so [surprise.region]
        # persist_s (not in the cache key) and the onset settings are scored without a replay
        if not (d / "regions.npy").is_file():
            raise UserError(f"bench: {d} has no regions.npy (a replay made before it): delete the cache entry")
        params = onset if onset is not None else channel_params(bench.config)
        channels = channel_series(np.load(d / "regions.npy", allow_pickle=False), rate, params)
    elif bench.config.surprise.detector == "region" and bench.config.surprise.region.persist_s > 0:
        raise UserError(f"bench: {d} has no regions.npy, which [surprise.region] persist_s needs: replay it again")
    signals = trigger_signals(load_signals(d / "signals.csv"), bench.config, rate, channels)
    latents = load_latents(d / "latents.npy", len(signals.t_s))
    present = [v for v, c in VARIANT_COLUMNS.items() if c in signals.columns and np.isfinite(signals.columns[c]).all()]
    policies = signal_policies(signals, rate, extractor_params(bench.config), bench.sweep_alphas, present)
    policies |= uniform_policies(duration, bench.periods)
    if bench.scenedetect:
        policies |= cached_scenedetect(item, bench, sha)
    ref = build_reference(ann, bench.tol_s)
    context = max(1, round_half_up(bench.context_s * rate))
    scores = {
        p: score(
            t,
            ref,
            duration,
            camera_fps=fps,
            tol=bench.tol_s,
            base_fps=bench.base_fps,
            window_s=bench.window_s,
            latents=latents,
            latent_times=signals.t_s,
            context=context,
        )
        for p, t in policies.items()
    }
    alpha = bench.operating_alpha
    ops = {p.method: t for p, t in policies.items() if p.knob == "alpha" and abs(p.value - alpha) < 1e-9}
    return VideoResult(item.name, duration, fps, scores, ops)


def run(bench: BenchConfig) -> dict[str, Any]:
    """Run the benchmark; returns (and writes to ``OUT/results.json``) pooled and per-video rows."""
    items = find_videos(bench.data_dir)
    bench.out_dir.mkdir(parents=True, exist_ok=True)
    executor = bench.executor if bench.executor is not None else SerialExecutor()
    task = dataclasses.replace(bench, executor=None)  # what each call gets (the executor stays here)
    by_item: dict[int, VideoResult] = {}
    with tqdm(total=len(items), unit="video", desc="bench", disable=not bench.progress) as bar:
        for i, res, exc in executor.map_unordered(bench_video, items, task):
            if exc is not None:
                raise exc
            by_item[i] = res
            bar.update()
    results = [by_item[i] for i in range(len(items))]
    common = set.intersection(*(set(r.scores) for r in results))
    pooled = rows({p: pool([r.scores[p] for r in results]) for p in common})
    per_video = {r.name: rows(r.scores) for r in results}
    alpha = bench.operating_alpha
    ops = operating_points(pooled, alpha)
    doc = {
        "videos": [{"name": r.name, "duration_s": r.duration_s, "camera_fps": r.camera_fps} for r in results],
        "operating_alpha": alpha,
        "tol_s": bench.tol_s,
        "base_fps": bench.base_fps,
        "window_s": bench.window_s,
        "operating_points": table_json(ops),
        "consensus": consensus_summary(pooled, alpha),
        "fronts": {key: fronts(pooled, key) for key, _ in PANELS},  # per method: [(bsr, value)]
        "pooled": pooled,
        "per_video": per_video,
        "operating_triggers": {r.name: r.triggers for r in results},
    }
    (bench.out_dir / "results.json").write_text(json.dumps(doc, indent=2, default=_json_default))
    (bench.out_dir / "table.json").write_text(
        json.dumps({"operating_points": doc["operating_points"], "consensus": doc["consensus"]}, indent=2)
    )
    title = f"Benchmark over {len(results)} video(s): {', '.join(r.name for r in results)}"
    (bench.out_dir / "table.md").write_text(markdown_report(pooled, per_video, alpha, title) + "\n")
    plot_pareto(pooled, bench.out_dir / "pareto.png", operating=ops)
    return doc


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
