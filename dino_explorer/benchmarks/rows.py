"""One benchmark row each: a full pipeline, a flow estimator, encoder session options, INT8
quality, replay speed. Every runner is a top-level function so it can run in a fresh process
(its own peak RSS); each returns a :class:`RowResult`.
"""

from __future__ import annotations

import itertools
import logging
import tempfile
import time
from collections.abc import Generator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from dino_explorer.benchmarks.models import ENCODERS, MOTIONS, EncoderSpec, ModelStore, MotionSpec
from dino_explorer.benchmarks.stats import LatencyStats, peak_rss_mb, summarize
from dino_explorer.companion.config import AnalysisConfig, Config, ModelsConfig, PredictorConfig
from dino_explorer.companion.perception.base import global_motion

if TYPE_CHECKING:  # streaming imports torch, which the "imports only" row must not pay for
    from dino_explorer.companion.surprise.streaming import PredictorMode

log = logging.getLogger(__name__)

Frame = tuple[int, float, np.ndarray]


@dataclass(frozen=True)
class RowContext:
    videos: tuple[Path, ...]
    frames: int
    warmup: int
    model_dir: Path
    threads: int = 0
    torch_threads: int = 0  # 0: [predictor] torch_threads default (1)
    replay_seconds: float = 30.0


@dataclass(frozen=True)
class PipelineSpec:
    encoder: str
    motion: str = "dis-fast"
    mode: PredictorMode = "window"
    overlap: bool = False
    ort_threads: int | None = None  # None: the context's --threads
    naive: bool = False  # also the naive baseline GRU (replay's configuration); off as in the daemon

    @property
    def name(self) -> str:
        tail = "overlap" if self.overlap else "seq"
        extra = "" if self.ort_threads is None else f"-ort{self.ort_threads}"
        extra += "+naive" if self.naive else ""
        return f"{self.encoder}+{self.motion}+{self.mode}-{tail}{extra}"


@dataclass(frozen=True)
class RowResult:
    kind: str  # pipeline | motion | ort | int8 | replay
    name: str
    label: str
    stages: dict[str, LatencyStats] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    skipped: str | None = None
    notes: tuple[str, ...] = ()


def chain_frames(videos: tuple[Path, ...], n: int) -> Generator[Frame, None, None]:
    """Up to ``n`` frames of the videos one after the other, times continuing across files."""
    from dino_explorer.companion.video import iter_frames

    k, offset, last = 0, 0.0, 0.0
    for path in itertools.cycle(videos):
        got = False
        for _i, t, rgb in iter_frames(path):
            if k >= n:
                return
            got, last = True, offset + t
            yield k, last, rgb
            k += 1
        if not got:
            return
        offset = last + 1.0 / 30.0


def needed_frames(ctx: RowContext, spec: EncoderSpec) -> int:
    return min(ctx.frames, spec.max_frames)


def _config(
    ctx: RowContext,
    enc: EncoderSpec,
    mot: MotionSpec,
    mode: PredictorMode,
    threads: int,
    store: ModelStore,
    rate_hz: float,
    naive: Literal["auto", "on", "off"] = "auto",
) -> Config:
    models = ModelsConfig(
        encoder="lite" if enc.kind == "lite" else "onnx",
        encoder_path="" if enc.kind == "lite" else str(store.encoder(enc)),
        motion=mot.kind,
        dis_preset=mot.preset if mot.kind == "dis" else "fast",
        flow_width=mot.width,
        motion_path=str(store.motion(mot)) if mot.kind == "raft" else "",
        threads=threads,
    )
    predictor = PredictorConfig(
        mode=mode, naive=naive, torch_threads=ctx.torch_threads or PredictorConfig.torch_threads
    )
    return Config(analysis=AnalysisConfig(rate_hz=rate_hz), models=models, predictor=predictor)


def run_motion(name: str, ctx: RowContext) -> RowResult:
    """The flow estimator alone on consecutive camera frames (its resize/grey included)."""
    from dino_explorer.companion.perception.registry import build_motion

    mot = MOTIONS[name]
    store = ModelStore(ctx.model_dir)
    n = min(ctx.frames, 60 if mot.kind == "raft" else ctx.frames)
    frames = [f for _k, _t, f in chain_frames(ctx.videos, n + ctx.warmup + 1)]
    cfg = _config(ctx, ENCODERS["lite"], mot, "window", ctx.threads, store, 30.0)
    est = build_motion(cfg.models)
    times = []
    for k in range(1, len(frames)):
        t0 = time.perf_counter()
        global_motion(est.flow(frames[k - 1], frames[k]))
        if k > ctx.warmup:
            times.append(time.perf_counter() - t0)
    stages = {"motion": summarize(times)}
    if mot.kind == "dis":  # the same pairs with a copy as ``prev``: its grey image is recomputed
        times = []
        for k in range(1, len(frames)):
            prev = frames[k - 1].copy()
            t0 = time.perf_counter()
            global_motion(est.flow(prev, frames[k]))
            if k > ctx.warmup:
                times.append(time.perf_counter() - t0)
        stages["motion_uncached"] = summarize(times)
    size = f"{mot.raft_size[1]}x{mot.raft_size[0]}" if mot.kind == "raft" else f"width {mot.width}"
    st = stages["motion"]
    metrics = {"fps": 1e3 / st.mean_ms, "peak_rss_mb": peak_rss_mb()}
    if "motion_uncached" in stages:
        metrics["uncached_mean_ms"] = stages["motion_uncached"].mean_ms
    return RowResult("motion", name, f"{name} ({size})", stages, metrics)


def run_ort_options(encoder: str, threads: int, graph_opt: str, arena: bool, ctx: RowContext) -> RowResult:
    """One onnxruntime session configuration of an encoder file, on real preprocessed frames."""
    import onnxruntime as ort

    from dino_explorer.companion.model_files.onnx_session import EncoderMeta, parse_meta, session_options
    from dino_explorer.companion.perception.encoders.onnx_dinov3 import preprocess

    enc = ENCODERS[encoder]
    path = ModelStore(ctx.model_dir).encoder(enc)
    opts = session_options(threads, graph_opt)  # type: ignore[arg-type]
    opts.enable_cpu_mem_arena = arena
    sess = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    meta = parse_meta(sess.get_modelmeta().custom_metadata_map, EncoderMeta, path)
    n = min(ctx.frames, enc.max_frames, 30)
    frames = [f for _k, _t, f in chain_frames(ctx.videos, n + ctx.warmup)]
    xs = [preprocess(f, meta.input_size, meta.mean, meta.std) for f in frames]
    times = []
    for k, x in enumerate(xs):
        t0 = time.perf_counter()
        sess.run(None, {"pixel_values": x})
        if k >= ctx.warmup:
            times.append(time.perf_counter() - t0)
    name = f"{encoder} threads={threads or 'default'} opt={graph_opt} arena={'on' if arena else 'off'}"
    st = summarize(times)
    return RowResult(
        "ort",
        name,
        name,
        {"encoder_run": st},
        {"fps": 1e3 / st.mean_ms, "peak_rss_mb": peak_rss_mb(), "threads": float(threads)},
    )


def run_int8_quality(encoder: str, ctx: RowContext, every: int = 4) -> RowResult:
    """Pooled-feature cosine of the INT8 encoder against its fp32 source on real frames."""
    from dino_explorer.companion.perception.encoders.onnx_dinov3 import OnnxDinoEncoder
    from dino_explorer.companion.video import iter_frames

    spec = ENCODERS[encoder]
    store = ModelStore(ctx.model_dir)
    fp32 = OnnxDinoEncoder(store.encoder(replace(spec, int8=False)), ctx.threads)
    int8 = OnnxDinoEncoder(store.encoder(spec), ctx.threads)
    cos = []
    for path in ctx.videos:
        for i, _t, rgb in iter_frames(path):
            if i % every:
                continue
            a = fp32.encode(rgb).pooled.astype(np.float64)
            b = int8.encode(rgb).pooled.astype(np.float64)
            cos.append(float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12))
    return RowResult(
        "int8",
        f"{encoder}-cosine",
        f"{spec.label} vs fp32, pooled cosine",
        metrics={
            "cosine_mean": float(np.mean(cos)),
            "cosine_min": float(np.min(cos)),
            "frames": float(len(cos)),
            "peak_rss_mb": peak_rss_mb(),
        },
        notes=(f"every {every}th frame of {', '.join(p.name for p in ctx.videos)}",),
    )


def long_dive(videos: tuple[Path, ...], seconds: float, out: Path, fps: float = 30.0) -> Path:
    """A ``seconds``-long H.264 file of the videos' frames played forwards and backwards, so the
    replay's fixed costs (start-up, plot) do not dominate a 4-second clip."""
    from fractions import Fraction

    import av

    from dino_explorer.companion.video import iter_frames

    frames = [rgb for p in videos for _i, _t, rgb in iter_frames(p)]
    n = int(round(seconds * fps))
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))
    h, w = frames[0].shape[:2]
    with av.open(str(out), "w") as container:
        stream = container.add_stream(
            "libx264", rate=Fraction(fps).limit_denominator(1001), options={"preset": "ultrafast"}
        )
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for k in range(n):
            f = frames[order[k % len(order)]]
            if f.shape[:2] != (h, w):
                continue
            for pkt in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                container.mux(pkt)
        for pkt in stream.encode(None):
            container.mux(pkt)
    return out


def run_replay_speed(encoder: str, mode: PredictorMode, ctx: RowContext, rate_hz: float = 10.0) -> RowResult:
    """``run_replay`` (the ``replay`` verb's library call) at ``rate_hz`` on a dive of
    ``ctx.replay_seconds``."""
    from dino_explorer.companion.replay import run_replay
    from dino_explorer.companion.surprise.detectors.registry import configured
    from dino_explorer.companion.video import probe

    enc = ENCODERS[encoder]
    store = ModelStore(ctx.model_dir)
    cfg = _config(ctx, enc, MOTIONS["dis-fast"], mode, ctx.threads, store, rate_hz)
    with tempfile.TemporaryDirectory() as tmp:
        video = long_dive(ctx.videos, ctx.replay_seconds, Path(tmp) / "dive.mp4")
        info = probe(video)
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_replay(video, Path(tmp) / "out", cfg, progress=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    duration = info.duration_s or res.n_samples / rate_hz
    return RowResult(
        "replay",
        f"replay-{encoder}-{mode}",
        f"replay {duration:.0f} s dive @ {rate_hz:g} Hz, {enc.label}, detector {configured(cfg)} "
        f"(GRU {mode} where a detector reads one)",
        metrics={
            "realtime_factor": duration / wall,
            "wall_s": wall,
            "duration_s": duration,
            # CPU seconds of every thread: what the machine's load does not inflate
            "cpu_s": cpu,
            "realtime_factor_cpu": duration / cpu,
            "samples": float(res.n_samples),
            "peak_rss_mb": peak_rss_mb(),
        },
        notes=(
            "dive = the clips played forwards and backwards; wall time includes start-up and "
            "writing signals.csv, latents.npy, triggers.json and the plot; the default "
            "configuration's detector alone, no --baselines (no GRU at all)",
        ),
    )


def run_signal_compare(
    encoder: str, ctx: RowContext, n_samples: int, variants: tuple[tuple[str, int], ...]
):  # -> SignalComparison
    """Streaming / every-k variants against the windowed GRU on the videos' cue sequence."""
    from dino_explorer.benchmarks.signal_compare import compare, cue_sequence
    from dino_explorer.companion.perception.registry import build_encoder, build_motion

    store = ModelStore(ctx.model_dir)
    cfg = _config(ctx, ENCODERS[encoder], MOTIONS["dis-fast"], "window", ctx.threads, store, 30.0)
    z, m = cue_sequence(ctx.videos, build_encoder(cfg.models), build_motion(cfg.models), n_samples)
    source = " + ".join(p.name for p in ctx.videos) + " (all frames, 30 Hz, ping-pong)"
    return compare(z, m, 30.0, source, ENCODERS[encoder].label, variants)


def run_gru_step(d_latent: int, backward: str, ctx: RowContext, steps: int = 60) -> RowResult:
    """One adapting windowed online step (L = 50, the default GRU) with PyTorch's GRU backward,
    the batched BPTT of :mod:`dino_explorer.companion.surprise.gru_bptt`, or the numpy GRU the daemon runs
    (:mod:`dino_explorer.companion.surprise.gru_numpy`, ``backward = "numpy"``), on a random cue sequence."""
    import torch
    from threadpoolctl import threadpool_limits

    from dino_explorer.companion.surprise.gru_numpy import init_weights
    from dino_explorer.companion.surprise.predictor_numpy import NumpyOnlinePredictor
    from dino_explorer.companion.surprise.predictor_online import OnlinePredictor, build_model

    threads = ctx.torch_threads or PredictorConfig.torch_threads
    torch.set_num_threads(threads)
    threadpool_limits(threads, user_api="blas")
    rng = np.random.default_rng(0)
    zs = rng.standard_normal((steps + 50, d_latent)).astype(np.float32)
    ms = rng.standard_normal((steps + 50, 2)).astype(np.float32)
    p: OnlinePredictor | NumpyOnlinePredictor
    if backward == "numpy":
        p = NumpyOnlinePredictor(init_weights(d_latent, 2, seed=0), window=50)
        how = "numpy GRU (gru_numpy), the daemon's"
    else:
        p = OnlinePredictor(build_model(d_latent, 2, seed=0), window=50)
        p.fast_bptt = backward == "bptt"
        how = "batched BPTT (gru_bptt)" if p.fast_bptt else "PyTorch GRU autograd"
    for z, m in zip(zs[:50], ms[:50], strict=True):  # fill the window
        p.step(z, m)
    times = []
    for z, m in zip(zs[50:], ms[50:], strict=True):
        t0 = time.perf_counter()
        p.step(z, m)
        times.append(time.perf_counter() - t0)
    st = summarize(times)
    return RowResult(
        "gru",
        f"gru-D{d_latent}-{backward}",
        f"window L=50, D={d_latent}: {how}",
        {"step": st},
        {"fps": 1e3 / st.mean_ms, "peak_rss_mb": peak_rss_mb()},
    )


def run_baseline_rss(ctx: RowContext) -> RowResult:
    """Peak RSS of a process that only imports the runtime (torch, onnxruntime, OpenCV, PyAV)."""
    import torch

    import dino_explorer.companion.engine
    import dino_explorer.companion.mavlink.messages
    import dino_explorer.companion.perception.encoders.onnx_dinov3
    import dino_explorer.companion.uplink.ring  # noqa: F401

    cuda = f" (CUDA {torch.version.cuda} build)" if torch.version.cuda else " (CPU build)"
    build = f"torch {torch.__version__}{cuda}"
    return RowResult("baseline", "imports", f"imports only: {build}", metrics={"peak_rss_mb": peak_rss_mb()})
