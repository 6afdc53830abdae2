"""Stage-by-stage speed benchmark of the companion pipeline (issue 7, docs/performance.md).

:func:`plan` turns a :class:`SpeedConfig` into tasks (pipeline rows, flow estimators,
onnxruntime session options, INT8 quality, replay speed, streaming-vs-window signal checks);
:func:`run` executes them — each in a fresh process by default, so every row's peak RSS is its
own and no row inherits another's onnxruntime arenas — and returns a :class:`SpeedReport` with
the machine description and the issue's targets checked (measured vs target, never asserted).
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dino_explorer.benchmarks import daemon_rate, pipeline, rows
from dino_explorer.benchmarks.machine import MachineInfo, machine_info
from dino_explorer.benchmarks.models import ENCODERS, MOTIONS
from dino_explorer.benchmarks.rows import PipelineSpec, RowContext, RowResult
from dino_explorer.benchmarks.signal_compare import DEFAULT_VARIANTS, SignalComparison
from dino_explorer.benchmarks.targets import TargetCheck, check_targets
from dino_explorer.companion.errors import UserError

if TYPE_CHECKING:
    from dino_explorer.companion.surprise.streaming import PredictorMode

log = logging.getLogger(__name__)

CLIPS_DIR = Path(__file__).resolve().parent.parent.parent.parent / "shared" / "data" / "noaa-rov-clips"
DEFAULT_VIDEOS = (CLIPS_DIR / "coral_trimmed.mp4", CLIPS_DIR / "shrimp_trimmed.mp4")
HEAVY = ("vitb16-224", "vitl16-512")  # encoder-bound: one (default) predictor mode is enough
OVERLAP_ENCODERS = ("lite", "vits16-224", "vits16-224-int8", "effl0-224", "dinov2s-l7")
DAEMON_ENCODERS = ("lite", "vits16-224-int8")  # the daemon-loop rows (issue 15: ViT-S/16 INT8 at 10 Hz)
KINDS = ("baseline", "pipeline", "daemon", "uplink", "gru", "motion", "ort", "int8", "replay", "signal")


@dataclass(frozen=True)
class SpeedConfig:
    videos: tuple[Path, ...] = DEFAULT_VIDEOS
    frames: int = 90
    warmup: int = 3
    encoders: tuple[str, ...] = tuple(ENCODERS)
    motions: tuple[str, ...] = tuple(MOTIONS)
    threads: int = 0
    torch_threads: int = 0
    model_dir: Path | None = None  # None: a temporary folder, removed afterwards
    isolate: bool = True
    signal_samples: int = 900  # 0: skip the streaming-vs-window signal comparison
    ort_options: bool = True
    replay: bool = True
    replay_seconds: float = 30.0
    quick: bool = False
    kinds: tuple[str, ...] = ()  # only these row kinds (() = all); see KINDS

    def __post_init__(self) -> None:
        for name, table, what in ((self.encoders, ENCODERS, "encoder"), (self.motions, MOTIONS, "motion")):
            for n in name:
                if n not in table:
                    raise UserError(f"unknown {what} {n!r}; valid choices: {', '.join(table)}")
        for kind in self.kinds:
            if kind not in KINDS:
                raise UserError(f"unknown row kind {kind!r}; valid choices: {', '.join(KINDS)}")
        if self.frames < 1 or self.warmup < 0:
            raise UserError(f"frames must be >= 1 and warmup >= 0 (got {self.frames}, {self.warmup})")
        for v in self.videos:
            if not Path(v).is_file():
                raise UserError(f"video {v}: no such file (pass --video FILE)")


def quick_config(**overrides: Any) -> SpeedConfig:
    """A short run: lite encoder and DIS only, a few frames, a short signal comparison."""
    base: dict[str, Any] = dict(
        frames=12,
        warmup=2,
        encoders=("lite",),
        motions=("dis-fast",),
        signal_samples=60,
        ort_options=False,
        replay=True,
        replay_seconds=6.0,
        quick=True,
    )
    base.update(overrides)
    return SpeedConfig(**base)


@dataclass(frozen=True)
class Task:
    kind: str
    func: Callable[..., Any]
    args: tuple[Any, ...]

    @property
    def title(self) -> str:
        a = self.args[0]
        return f"{self.kind} {a.name if isinstance(a, (PipelineSpec, daemon_rate.DaemonRateSpec)) else a}"


@dataclass(frozen=True)
class SpeedReport:
    machine: MachineInfo
    config: dict[str, Any]
    rows: tuple[RowResult, ...]
    signals: tuple[SignalComparison, ...]
    targets: tuple[TargetCheck, ...]
    wall_s: float
    started: str
    command: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def plan(cfg: SpeedConfig) -> list[Task]:
    usable = machine_info().usable_cpus
    tasks: list[Task] = [Task("baseline", rows.run_baseline_rss, ("imports",))]
    for e in cfg.encoders:  # the daemon's configuration: compensated GRU only (naive "auto" = off)
        modes: tuple[PredictorMode, ...] = ("window",) if e in HEAVY else ("window", "stream")
        for mode in modes:
            tasks.append(Task("pipeline", pipeline.run_pipeline, (PipelineSpec(e, "dis-fast", mode),)))
    if "vits16-224" in cfg.encoders:  # what the naive baseline GRU costs beside it (replay's configuration)
        spec = PipelineSpec("vits16-224", "dis-fast", "window", naive=True)
        tasks.append(Task("pipeline", pipeline.run_pipeline, (spec,)))
    for e in cfg.encoders:
        if e in OVERLAP_ENCODERS:
            tasks.append(
                Task("pipeline", pipeline.run_pipeline, (PipelineSpec(e, "dis-fast", "stream", overlap=True),))
            )
    if "vits16-224" in cfg.encoders:  # encoder on one core, everything else on the other
        tasks.append(
            Task(
                "pipeline",
                pipeline.run_pipeline,
                (PipelineSpec("vits16-224", "dis-fast", "stream", overlap=True, ort_threads=1),),
            )
        )
    for e in cfg.encoders:  # the daemon's frame loop: camera 30 FPS, analysis 10 Hz, every stage's CPU
        if e in DAEMON_ENCODERS:
            for mode in ("window", "stream"):
                tasks.append(Task("daemon", daemon_rate.run_daemon_rate, (daemon_rate.DaemonRateSpec(e, mode),)))
    for regime in ("base", "full"):
        tasks.append(Task("uplink", daemon_rate.run_video_out, (regime,)))
    for d in (24,) if cfg.quick else (24, 384):  # lite / ViT-S latents
        for backward in ("autograd", "bptt", "numpy"):
            tasks.append(Task("gru", rows.run_gru_step, (d, backward)))
    for mname in cfg.motions:
        tasks.append(Task("motion", rows.run_motion, (mname,)))
    if cfg.ort_options and "vits16-224" in cfg.encoders:
        for threads, opt, arena in (
            (1, "all", True),
            (usable, "all", True),
            (usable, "basic", True),
            (usable, "disable", True),
            (usable, "all", False),
        ):
            tasks.append(Task("ort", rows.run_ort_options, ("vits16-224", threads, opt, arena)))
    for e in cfg.encoders:
        if ENCODERS[e].int8:
            tasks.append(Task("int8", rows.run_int8_quality, (e,)))
    if cfg.replay:
        for e, mode in (
            ("lite", "window"),
            ("lite", "stream"),
            ("vits16-224", "window"),
            ("vits16-224", "stream"),
            ("vits16-224-int8", "stream"),
            ("effl0-224", "stream"),
            ("dinov2s-l7", "stream"),
        ):
            if e in cfg.encoders:
                tasks.append(Task("replay", rows.run_replay_speed, (e, mode)))
    if cfg.signal_samples > 0:
        sig_encoders = ["lite"] + (["vits16-224"] if "vits16-224" in cfg.encoders and not cfg.quick else [])
        for e in sig_encoders:
            tasks.append(Task("signal", rows.run_signal_compare, (e,)))
    return [t for t in tasks if not cfg.kinds or t.kind in cfg.kinds]


def _call(task: Task, ctx: RowContext, cfg: SpeedConfig) -> Any:
    import torch

    if task.kind == "baseline":
        return task.func(ctx)

    before = torch.get_num_threads()
    if ctx.torch_threads or task.kind == "signal":  # the signal check is not a timing: one thread
        torch.set_num_threads(ctx.torch_threads or 1)
    try:
        if task.kind == "signal":
            variants = DEFAULT_VARIANTS if not cfg.quick else (("window", 1), ("stream", 1), ("window", 5))
            return task.func(*task.args, ctx, cfg.signal_samples, variants)
        return task.func(*task.args, ctx)
    finally:
        torch.set_num_threads(before)


def _run_isolated(task: Task, ctx: RowContext, cfg: SpeedConfig) -> Any:
    mp = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=mp) as pool:
        return pool.submit(_call, task, ctx, cfg).result()


def _skipped(task: Task, reason: str) -> RowResult:
    return RowResult(task.kind, task.title, task.title, skipped=reason)


def run(
    cfg: SpeedConfig,
    progress: Callable[[str], None] | None = None,
    command: str = "",
    on_partial: Callable[[SpeedReport], None] | None = None,
) -> SpeedReport:
    """Run every task of :func:`plan`; ``on_partial`` gets the report so far after each task."""
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    t0 = time.perf_counter()
    machine = machine_info()
    tmp = None if cfg.model_dir is not None else tempfile.mkdtemp(prefix="bench-models-")
    model_dir = Path(cfg.model_dir) if cfg.model_dir is not None else Path(tmp)  # type: ignore[arg-type]
    ctx = RowContext(
        tuple(Path(v) for v in cfg.videos),
        cfg.frames,
        cfg.warmup,
        model_dir,
        cfg.threads,
        cfg.torch_threads,
        cfg.replay_seconds,
    )
    results: list[RowResult] = []
    signals: list[SignalComparison] = []
    try:
        tasks = plan(cfg)
        for k, task in enumerate(tasks, 1):
            if progress is not None:
                progress(f"[{k}/{len(tasks)}] {task.title}")
            try:
                out = _run_isolated(task, ctx, cfg) if cfg.isolate else _call(task, ctx, cfg)
            except UserError as exc:
                results.append(_skipped(task, str(exc)))
                continue
            except Exception as exc:  # one failing row must not lose the others' numbers
                log.warning("benchmark row %s failed: %s", task.title, exc, exc_info=True)
                results.append(_skipped(task, f"failed: {exc.__class__.__name__}: {str(exc)[:200]}"))
                continue
            (signals if isinstance(out, SignalComparison) else results).append(out)
            if on_partial is not None:
                on_partial(_report(cfg, machine, results, signals, t0, started, command))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return _report(cfg, machine, results, signals, t0, started, command)


def _report(
    cfg: SpeedConfig,
    machine: MachineInfo,
    results: list[RowResult],
    signals: list[SignalComparison],
    t0: float,
    started: str,
    command: str,
) -> SpeedReport:
    cfg_dict = {
        k: (str(v) if isinstance(v, Path) else [str(x) for x in v] if k == "videos" else v)
        for k, v in dataclasses.asdict(cfg).items()
    }
    notes = (
        "pipeline rows run every decoded frame as an analysis frame (analysis rate = camera rate), "
        "so e2e FPS is the highest analysis rate the machine sustains; each step runs the paper detector's "
        "compensated GRU with its online SGD step beside the default detector (replay --baselines paper; "
        "the daemon's default steps no GRU); +naive rows add the naive baseline GRU",
        f"load average (1 min) at the end: {os.getloadavg()[0]:.2f}",
    )
    return SpeedReport(
        machine,
        cfg_dict,
        tuple(results),
        tuple(signals),
        tuple(check_targets(results)),
        time.perf_counter() - t0,
        started,
        command,
        notes,
    )
