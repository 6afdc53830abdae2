"""Pipeline rows: decode -> ``Engine.step`` -> MAVLink encode -> uplink encode at the camera rate.

``-seq`` rows run the stages one after another on one thread. ``-overlap`` rows run what the
daemon runs with ``[analysis] overlap = true``: a capture thread (:class:`FrameReader`: bounded
queue, stop event, the producer's exception re-raised in the consumer, always joined) feeds a
loop that plays the daemon's frame loop (submit to :class:`~dino_explorer.companion.analysis_worker.AnalysisWorker`,
H.264-encode every frame, MAVLink-encode each result), while the worker encodes frame ``t+1`` on
its encoder thread during flow / predictors / extractor of frame ``t``.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dino_explorer.benchmarks.models import ENCODERS, MOTIONS, ModelStore
from dino_explorer.benchmarks.rows import (
    Frame,
    PipelineSpec,
    RowContext,
    RowResult,
    _config,
    chain_frames,
    needed_frames,
)
from dino_explorer.benchmarks.stats import LatencyStats, peak_rss_mb, summarize
from dino_explorer.companion.queues import put_while

_END = object()


class FrameReader:
    """Iterate ``source`` on a thread; ``next()`` blocks on a bounded queue."""

    def __init__(self, source: Iterator[tuple[int, float, np.ndarray]], maxsize: int = 4) -> None:
        self._source = source
        self._q: queue.Queue[object] = queue.Queue(maxsize=maxsize)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        return put_while(self._q, item, lambda: not self._stop.is_set())

    def _run(self) -> None:
        try:
            for item in self._source:
                if not self._put(item):
                    return
        except BaseException as exc:  # re-raised in the consumer
            self._error = exc
        self._put(_END)

    def __iter__(self) -> FrameReader:
        return self

    def __next__(self) -> tuple[int, float, np.ndarray]:
        item = self._q.get()
        if item is _END:
            if self._error is not None:
                raise self._error
            raise StopIteration
        return item  # type: ignore[return-value]

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        while True:  # unblock a producer waiting on a full queue
            try:
                self._q.get_nowait()
            except queue.Empty:
                break
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise RuntimeError("capture thread did not stop")


def _encoder_alone(encoder, source: Iterator[Frame], warmup: int) -> LatencyStats:
    """The encoder alone over the frames the pipeline times (decoded again, one at a time, so the
    row's peak RSS is not inflated by a list of frames the daemon would never hold)."""
    times = []
    for k, (_i, _t, f) in enumerate(source):
        t0 = time.perf_counter()
        encoder.encode(f)
        if k >= warmup:
            times.append(time.perf_counter() - t0)
    return summarize(times)


def _preprocess_stats(encoder, source: Iterator[Frame]) -> LatencyStats | None:
    """Resize + normalise of the ONNX encoders (part of their ``encoder`` time)."""
    meta = getattr(encoder, "meta", None)
    if meta is None:
        return None
    from dino_explorer.companion.perception.encoders.onnx_dinov3 import preprocess

    times = []
    for _i, _t, f in source:
        t0 = time.perf_counter()
        preprocess(f, meta.input_size, meta.mean, meta.std)
        times.append(time.perf_counter() - t0)
    return summarize(times)


def _forward_only(engine, zs: list[np.ndarray], cues: list[np.ndarray]) -> list[float]:
    """Per-step time of the compensated predictor without its online update, same inputs."""
    from dino_explorer.companion.surprise.predictor_numpy import NumpyStreamingPredictor, make_online

    p = engine.stages.comp_predictor
    twin = make_online(
        p.weights.copy(),
        "stream" if isinstance(p, NumpyStreamingPredictor) else "window",
        p.window,
        0.0,
        p.lam,
        False,
        1,
        p.cue_align,
    )
    times = []
    for z, c in zip(zs, cues, strict=True):  # appended together, one pair a step
        t0 = time.perf_counter()
        twin.step(z, c)
        times.append(time.perf_counter() - t0)
    return times


def run_pipeline(spec: PipelineSpec, ctx: RowContext) -> RowResult:
    """End-to-end analysis steps at the camera rate: decode -> Engine.step -> MAVLink -> uplink."""
    import torch

    from dino_explorer.benchmarks.io_stages import MavlinkEncodeStage, UplinkEncodeStage
    from dino_explorer.companion.engine import Engine

    enc, mot = ENCODERS[spec.encoder], MOTIONS[spec.motion]
    store = ModelStore(ctx.model_dir)
    threads = ctx.threads if spec.ort_threads is None else spec.ort_threads
    n = needed_frames(ctx, enc)
    ctx = replace(ctx, warmup=min(ctx.warmup, enc.max_warmup))
    fps_cam = 30.0
    # what is measured is the GRU pipeline: the paper's compensated GRU runs beside the default
    engine = Engine.from_config(
        _config(ctx, enc, mot, spec.mode, threads, store, fps_cam, "on" if spec.naive else "off"), baselines=("paper",)
    )
    alone = _encoder_alone(engine.encoder, chain_frames(ctx.videos, n + ctx.warmup), ctx.warmup)
    prep = _preprocess_stats(engine.encoder, chain_frames(ctx.videos, n))
    first = chain_frames(ctx.videos, 1)
    h, w = next(first)[2].shape[:2]
    first.close()
    stages = _STAGES + (("predictor_naive",) if spec.naive else ()) + (("input_wait",) if spec.overlap else ())
    loop = _Loop(ctx, MavlinkEncodeStage(), UplinkEncodeStage(w, h, fps_cam), {k: [] for k in stages})
    source = chain_frames(ctx.videos, n + ctx.warmup)
    try:
        wall = _overlapped(engine, source, loop) if spec.overlap else _sequential(engine, source, loop)
    finally:
        loop.up.close()
    rec = loop.rec
    fwd = _forward_only(engine, loop.zs, loop.cues)
    st = {k: summarize(v) for k, v in rec.items()}
    if prep is not None:
        st["preprocess"] = prep
    st["predictor_fwd"] = summarize(fwd)
    st["online_update"] = summarize([max(0.0, a - b) for a, b in zip(rec["predictor_comp"], fwd, strict=False)])
    st["encoder_alone"] = alone
    n_done = len(rec["latency"])
    fps = n_done / wall if wall > 0 else float("nan")
    enc_fps = 1e3 / alone.mean_ms if alone.mean_ms > 0 else float("nan")
    metrics = {
        "fps": fps,
        "encoder_alone_fps": enc_fps,
        "overhead": enc_fps / fps - 1.0,
        "frames": float(n_done),
        "peak_rss_mb": peak_rss_mb(),
        "ort_threads": float(threads),
        "torch_threads": float(torch.get_num_threads()),
    }
    label = (
        f"{enc.label} + {spec.motion} + GRU {spec.mode}"
        + (" + naive GRU" if spec.naive else "")
        + (" overlapped" if spec.overlap else "")
    )
    notes = (
        (
            "the daemon's AnalysisWorker with [analysis] overlap = true (encoder one frame ahead on its "
            "own thread) fed by a capture thread; the main thread submits, runs the video output of every frame and "
            "MAVLink-encodes each result as the daemon's frame loop does; latency = from the engine taking "
            "the frame (encoder start) to the frame loop taking its result; input wait = how long the "
            "frame waited for the engine before that (a file queues frames; a live camera drops them); "
            "decode = wait for the capture thread",
        )
        if spec.overlap
        else ()
    )
    return RowResult("pipeline", spec.name, label, st, metrics, notes=notes)


_STAGES = (
    "decode",
    "encoder",
    "motion",
    "predictor_comp",
    "extractor",
    "mavlink_encode",
    "uplink_encode",
    "step_total",
    "latency",
)


@dataclass
class _Loop:
    ctx: RowContext
    mav: Any
    up: Any
    rec: dict[str, list[float]]
    zs: list[np.ndarray] = field(default_factory=list)
    cues: list[np.ndarray] = field(default_factory=list)

    def engine_stages(self, r: Any) -> None:
        tm = dict(r.timings)
        tm["predictor_comp"] = tm.pop("detector_paper")
        if "detector_naive" in tm:
            tm["predictor_naive"] = tm.pop("detector_naive")
        # the rest of the step: the configured detector, Direct Δz and the extractor
        tm["extractor"] = sum(v for k, v in tm.items() if k.startswith("detector_") or k == "extractor")
        for k in ("encoder", "motion", "predictor_comp", "extractor"):
            self.rec[k].append(tm[k])
        if "predictor_naive" in self.rec:
            self.rec["predictor_naive"].append(tm["predictor_naive"])
        self.zs.append(r.z)
        self.cues.append(r.cue)


def _timed(source: Iterator[Frame]) -> Iterator[tuple[float, float, Frame]]:
    """``(decode start, decode seconds, frame)`` for each frame of ``source``."""
    while True:
        t0 = time.perf_counter()
        frame = next(source, None)
        if frame is None:
            return
        yield t0, time.perf_counter() - t0, frame


def _sequential(engine: Any, source: Iterator[Frame], loop: _Loop) -> float:
    """One thread: decode, step, MAVLink encode, uplink encode; latency from the decode's start."""
    rec, warmup = loop.rec, loop.ctx.warmup
    wall0, k, t_prev = 0.0, 0, time.perf_counter()
    for t_dec0, t_dec, (_i, t_s, rgb) in _timed(source):
        r = engine.step(rgb, t_s)
        t1 = time.perf_counter()
        loop.mav(r)
        t2 = time.perf_counter()
        loop.up(rgb, t_s)
        t3 = time.perf_counter()
        if k == warmup:
            wall0 = t_prev
        if k >= warmup:
            loop.engine_stages(r)
            rec["decode"].append(t_dec)
            rec["mavlink_encode"].append(t2 - t1)
            rec["uplink_encode"].append(t3 - t2)
            rec["step_total"].append(t3 - t_prev)
            rec["latency"].append(t3 - t_dec0)
        t_prev = t3
        k += 1
    return time.perf_counter() - wall0


def _overlapped(engine: Any, source: Iterator[Frame], loop: _Loop) -> float:
    """The daemon's worker with the encoder a frame ahead; this thread plays the frame loop."""
    from dino_explorer.companion.analysis_worker import AnalysisWorker

    rec, warmup = loop.rec, loop.ctx.warmup
    submitted: dict[int, float] = {}
    worker = AnalysisWorker(engine, lambda t: None, block=True, overlap=True)

    def take() -> None:
        for r in worker.results():
            t0 = time.perf_counter()
            loop.mav(r)
            if r.index >= warmup:
                loop.engine_stages(r)
                rec["mavlink_encode"].append(time.perf_counter() - t0)
                # from the engine taking the frame (its encoder start) to the result being taken
                rec["input_wait"].append(r.timings["input_wait"])
                rec["latency"].append(t0 - submitted.pop(r.index) - r.timings["input_wait"])
        worker.check()

    reader = FrameReader(source)
    worker.start()
    wall0, k, t_prev = 0.0, 0, time.perf_counter()
    try:
        for _t_dec0, t_dec, (_i, t_s, rgb) in _timed(reader):
            submitted[k] = time.perf_counter()  # the engine numbers its steps 0, 1, ... in submission order
            worker.submit(t_s, rgb)
            t1 = time.perf_counter()
            loop.up(rgb, t_s)
            t2 = time.perf_counter()
            take()
            if k == warmup:
                wall0 = t_prev
            if k >= warmup:
                rec["decode"].append(t_dec)
                rec["uplink_encode"].append(t2 - t1)
                rec["step_total"].append(time.perf_counter() - t_prev)
            t_prev = time.perf_counter()
            k += 1
        worker.drain(120.0)
        take()
        return time.perf_counter() - wall0
    finally:
        worker.stop(10.0)
        reader.close()
