"""The real daemon at the camera rate with the analysis at its own rate (issue 15).

``daemon`` rows (:func:`run_daemon_rate`) run :class:`dino_explorer.companion.daemon.Daemon` itself -- its frame
loop, analysis worker (encoder one frame ahead), video output (the policy, the ring of raw frames,
the H.264 encode of the frames that go up or into a clip, the RTP uplink to a loopback socket,
the clips), the trigger announcements into its event log -- fed by :class:`FootageSource`, a frame
source that hands the footage's frames (decoded beforehand, so decoding is not in the row) one
after another as fast as the daemon takes them (``realtime = False``: every analysis-rate frame
is analysed), with ``[mavlink] enabled = false`` (the daemon's own null vehicle). The row reports
the process's CPU time per second of camera time, the encoder's share of it (the encoder alone
on the same analysis frames, timed beforehand) and the rest as a ratio of the encoder's.

``uplink`` rows (:func:`run_video_out`) time the video output alone on the same footage, at
the base rate only (no trigger) and with every frame at the full rate (a trigger every
``2 window_s``), with the bytes the RTP receiver got.
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dino_explorer.benchmarks.models import ENCODERS, MOTIONS, ModelStore
from dino_explorer.benchmarks.rows import RowContext, RowResult, _config, chain_frames, needed_frames
from dino_explorer.benchmarks.stats import peak_rss_mb, summarize
from dino_explorer.companion.config import ClipsConfig, UplinkConfig

CAMERA_FPS = 30.0
NON_ENCODER = ("video_out", "analysis", "mavlink_encode", "announce")  # the work besides the encoder


@dataclass(frozen=True)
class DaemonRateSpec:
    encoder: str
    mode: str = "window"
    rate_hz: float = 10.0

    @property
    def name(self) -> str:
        return f"daemon-{self.encoder}+dis-fast+{self.mode}@{self.rate_hz:g}Hz"


class UdpSink:
    """A loopback UDP receiver that counts what arrives (the topside end of the uplink)."""

    def __init__(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.1)
        self.port = self._sock.getsockname()[1]
        self.bytes = self.packets = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-sink", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            self.bytes += len(data)
            self.packets += 1

    def close(self) -> None:
        time.sleep(0.2)  # what is still in flight
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


class Meter:
    """Wall time per call and CPU time (all threads) in total, per stage."""

    def __init__(self) -> None:
        self.wall: dict[str, list[float]] = defaultdict(list)
        self.cpu: dict[str, float] = defaultdict(float)
        self.on = False  # off during the warm-up

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            if self.on:
                self.wall[stage].append(time.perf_counter() - w0)
                self.cpu[stage] += time.process_time() - c0


def _video_out(tmp: Path, port: int, videos: tuple[Path, ...]) -> Any:
    """The daemon's video output with its defaults, sized as the daemon sizes it: by the first frame."""
    from dino_explorer.companion.uplink.video_out import VideoOut
    from dino_explorer.companion.video import probe

    info = probe(videos[0])
    return VideoOut(
        UplinkConfig(host="127.0.0.1", port=port),
        ClipsConfig(),
        tmp / "clips",
        tmp / "uplink.sdp",
        CAMERA_FPS,
        (info.width, info.height),
    )


class FootageSource:
    """A :class:`~dino_explorer.companion.camera.FrameSource` over frames in memory: each ``get`` hands the next
    one (no pacing), then ``finished`` ends the daemon's loop."""

    fps = CAMERA_FPS
    realtime = False

    def __init__(self, frames: list[tuple[float, Any]]) -> None:
        self._frames = frames
        self._next = 0

    def start(self) -> None:
        pass

    def get(self, timeout_s: float) -> Any:
        from dino_explorer.companion.camera import CapturedFrame

        if self._next >= len(self._frames):
            return None
        t_s, rgb = self._frames[self._next]
        self._next += 1
        return CapturedFrame(self._next - 1, t_s, rgb)

    def check(self) -> None:
        pass

    def stop(self, timeout_s: float = 2.0) -> None:
        pass

    @property
    def finished(self) -> bool:
        return self._next >= len(self._frames)

    def events(self) -> list[tuple[str, str]]:
        return []


def run_daemon_rate(spec: DaemonRateSpec, ctx: RowContext) -> RowResult:
    """The real daemon over the footage; see the module docstring."""
    from dino_explorer.companion.config import CameraConfig, LoggingConfig, MavlinkConfig, StateConfig
    from dino_explorer.companion.daemon import Daemon
    from dino_explorer.companion.video import RateGate

    enc = ENCODERS[spec.encoder]
    store = ModelStore(ctx.model_dir)
    n_steps = needed_frames(ctx, enc)
    n_cam = int(round(n_steps * CAMERA_FPS / spec.rate_hz))
    frames = [(t_s, rgb) for _i, t_s, rgb in chain_frames(ctx.videos, n_cam)]
    sink = UdpSink()
    with tempfile.TemporaryDirectory(prefix="bench-daemon-") as tmp:
        base = _config(ctx, enc, MOTIONS["dis-fast"], spec.mode, ctx.threads, store, spec.rate_hz, "off")
        cfg = replace(
            base,
            camera=CameraConfig(source="footage", realtime=False),
            mavlink=MavlinkConfig(enabled=False),
            uplink=UplinkConfig(host="127.0.0.1", port=sink.port),
            clips=ClipsConfig(http_enabled=False),
            state=StateConfig(dir=str(Path(tmp) / "state")),
            logging=LoggingConfig(status_interval_s=0.0),
        )
        daemon = Daemon(cfg, FootageSource(frames))
        engine, worker = daemon.services.engine, daemon.services.worker
        # the encoder alone on the analysis frames, for its share of the daemon's CPU time
        gate = RateGate(spec.rate_hz)
        analysed = [rgb for t_s, rgb in frames if gate.accept(t_s)]
        c0 = time.process_time()
        for rgb in analysed:
            engine.encode(rgb)
        encoder_cpu = time.process_time() - c0
        results: list[Any] = []
        take = worker.results

        def tee() -> list[Any]:  # the daemon's own results, also kept for their stage timings
            out = take()
            results.extend(out)
            return out

        worker.results = tee  # type: ignore[method-assign]
        w0, c0, t0 = time.perf_counter(), time.process_time(), time.thread_time()
        try:
            daemon.run()
        finally:
            sink.close()
        wall, cpu, loop_cpu = time.perf_counter() - w0, time.process_time() - c0, time.thread_time() - t0
        events = daemon.services.events.count
        led = daemon.services.video.ledger()
    cam_s = daemon.frames / CAMERA_FPS
    per_s = 1e3 / cam_s  # CPU seconds -> ms per second of camera time
    other = cpu - encoder_cpu
    enc_wall = sum(r.timings["encoder"] for r in results)
    metrics = {
        "frames": float(daemon.frames),
        "steps": float(daemon.steps),
        "skipped": float(worker.skipped),
        "triggers": float(events),
        "camera_fps": daemon.frames / wall,
        "cpu_ms_s": cpu * per_s,
        "encoder_cpu_ms_s": encoder_cpu * per_s,
        "other_cpu_ms_s": other * per_s,
        "video_cpu_ms_s": loop_cpu * per_s,  # the frame loop's thread: video out, messages, announcements
        "analysis_cpu_ms_s": (other - loop_cpu) * per_s,  # the rest: flow, detector, extractor, x264 threads
        "ratio_cpu": other / encoder_cpu,
        "ratio_cpu_with_decode": other / encoder_cpu,  # frames come decoded: no capture decode here
        "ratio_wall": (wall - enc_wall) / enc_wall if enc_wall > 0 else float("nan"),
        "uplink_kbit_s": 8e-3 * sink.bytes / cam_s,
        "live_frames": float(led.live) if led is not None else 0.0,
        "peak_rss_mb": peak_rss_mb(),
        "fps": daemon.frames / wall,
    }
    keys = sorted({k for r in results for k in r.timings})
    stages = {k: summarize([r.timings[k] for r in results if k in r.timings]) for k in keys}
    label = (
        f"daemon: {enc.label} + dis-fast, detector {cfg.surprise.detector}, analysis {spec.rate_hz:g} Hz "
        "of a 30 FPS source"
    )
    notes = (
        f"the real Daemon (FootageSource, null vehicle): per second of camera time {cpu * per_s:.0f} ms CPU, "
        f"the encoder alone {encoder_cpu * per_s:.0f}; the frame loop's thread {loop_cpu * per_s:.0f}; "
        f"{int(daemon.steps)} steps, {events} triggers",
    )
    return RowResult("daemon", spec.name, label, stages, metrics, notes=notes)


def run_video_out(regime: str, ctx: RowContext) -> RowResult:
    """The video output alone: ``base`` (no trigger: the base rate goes up) or ``full`` (a
    trigger every 2 window_s seconds, ahead: every frame goes up at the full rate)."""
    window = UplinkConfig().window_s
    n = 3 * ctx.frames + ctx.warmup  # 9 s of camera at the default --frames 90
    meter = Meter()
    sink = UdpSink()
    with tempfile.TemporaryDirectory(prefix="bench-uplink-") as tmp:
        video = _video_out(Path(tmp), sink.port, ctx.videos)
        next_trig, seq = 0.0, 0
        try:
            for k, (i, t_s, rgb) in enumerate(chain_frames(ctx.videos, n)):
                meter.on = k >= ctx.warmup
                if regime == "full" and t_s >= next_trig:
                    video.trigger(seq, t_s + window)  # [t, t + 2w] at the full rate from now
                    seq, next_trig = seq + 1, t_s + 2 * window
                with meter("video_out"):
                    video.frame(i, t_s, rgb)
        finally:
            with meter("close"):
                video.close()
            sink.close()
        busy = sum(meter.wall["video_out"])
    frames = len(meter.wall["video_out"])
    led = video.ledger()
    metrics = {
        "frames": float(frames),
        "live_frames": float(led.live),
        "cpu_ms_frame": 1e3 * meter.cpu["video_out"] / frames,
        "wall_ms_frame": 1e3 * busy / frames,
        "fps": frames / busy,
        "uplink_kbit_s": 8e-3 * sink.bytes / (frames / CAMERA_FPS),
        "peak_rss_mb": peak_rss_mb(),
    }
    label = f"video out alone, {'base rate only' if regime == 'base' else 'every frame at the full rate'}"
    return RowResult("uplink", f"uplink-{regime}", label, {"video_out": summarize(meter.wall["video_out"])}, metrics)
