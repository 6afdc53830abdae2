"""The daemon's frame loop at the camera rate with the analysis at its own rate (issue 15).

``daemon`` rows (:func:`run_daemon_rate`) play what ``dino-explorer run`` does with one camera
frame after another from the footage (30 FPS, as fast as the machine goes, on one thread):
the video output of every frame (:class:`~companion.uplink.video_out.VideoOut`: the policy,
the ring of raw frames, the H.264 encode of the frames that go up or into a clip, the RTP uplink
to a loopback socket, the clips), and at
the analysis rate (10 Hz, the daemon's :class:`~companion.video.RateGate`) the encoder, then
flow + predictor + extractor (``Engine.step_encoded``), the MAVLink messages of the step and
each trigger's announcement (event log, STATUSTEXT, CAMERA_IMAGE_CAPTURED, its clip). Every
stage is timed in wall time and in CPU time of the whole process (``time.process_time``, so
the encoder's onnxruntime threads and x264's threads count), and the row reports the work
besides the encoder per second of camera time as a ratio of the encoder's.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import ClipsConfig, UplinkConfig
from dino_explorer.benchmarks.models import ENCODERS, MOTIONS, ModelStore
from dino_explorer.benchmarks.rows import RowContext, RowResult, _config, chain_frames, needed_frames
from dino_explorer.benchmarks.stats import peak_rss_mb, summarize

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
    from companion.uplink.video_out import VideoOut
    from companion.video import probe

    info = probe(videos[0])
    return VideoOut(
        UplinkConfig(host="127.0.0.1", port=port),
        ClipsConfig(),
        tmp / "clips",
        tmp / "uplink.sdp",
        CAMERA_FPS,
        (info.width, info.height),
    )


def run_daemon_rate(spec: DaemonRateSpec, ctx: RowContext) -> RowResult:
    """The daemon's frame loop on one thread; see the module docstring."""
    from pymavlink.dialects.v20 import common as mav

    import companion.mavlink  # noqa: F401  (MAVLink 2 before pymavlink loads)
    from companion.announce import Announcer
    from companion.engine import Engine
    from companion.eventlog import EventLog
    from companion.mavlink import messages
    from companion.video import RateGate

    enc = ENCODERS[spec.encoder]
    store = ModelStore(ctx.model_dir)
    n_steps = needed_frames(ctx, enc)
    per_step = CAMERA_FPS / spec.rate_hz
    warm_cam = int(round(ctx.warmup * per_step))
    n_cam = warm_cam + int(round(n_steps * per_step))
    engine = Engine.from_config(  # as the daemon builds it: no baselines
        _config(ctx, enc, MOTIONS["dis-fast"], spec.mode, ctx.threads, store, spec.rate_hz, "off")
    )
    gate = RateGate(spec.rate_hz)
    link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    wire = [0]

    def send(msg: Any) -> None:
        wire[0] += len(msg.pack(link))

    meter = Meter()
    timings: dict[str, list[float]] = defaultdict(list)
    sink = UdpSink()
    with tempfile.TemporaryDirectory(prefix="bench-daemon-") as tmp:
        video = _video_out(Path(tmp), sink.port, ctx.videos)
        events = EventLog(Path(tmp) / "events.jsonl", exclusive=True)

        def clip_for(seq: int, t_s: float) -> tuple[str, str]:
            clip = video.trigger(seq, t_s)
            return (str(clip), f"http://127.0.0.1/{clip.name}") if clip else ("", "")

        announcer = Announcer(events, send, clip_for=clip_for)
        source = chain_frames(ctx.videos, n_cam)
        k, n_trig, wall0 = 0, 0, time.perf_counter()
        try:
            while True:
                if k == warm_cam:
                    meter.on, wall0 = True, time.perf_counter()
                with meter("decode"):
                    frame = next(source, None)
                if frame is None:
                    break
                i, t_s, rgb = frame
                with meter("video_out"):
                    video.frame(i, t_s, rgb)
                if gate.accept(t_s):
                    t0 = time.perf_counter()
                    with meter("encoder"):
                        encoding = engine.encode(rgb)
                    with meter("analysis"):
                        r = engine.step_encoded(rgb, encoding, time.perf_counter() - t0, t_s)
                    with meter("mavlink_encode"):
                        send(messages.named_value_float("SURPRISE", r.s_comp, int(r.t_s * 1000)))
                    with meter("announce"):
                        for trig in r.triggers:
                            announcer.trigger(trig, r.t_s)
                            n_trig += 1
                    if meter.on:
                        for key, seconds in r.timings.items():
                            if key != "encoder":
                                timings[key].append(seconds)
                k += 1
            wall = time.perf_counter() - wall0
        finally:
            video.close()
            events.close()
            sink.close()
    cam_frames = len(meter.wall["decode"]) - 1  # the last decode call found the end
    cam_s = cam_frames / CAMERA_FPS
    cpu = {s: 1e3 * meter.cpu[s] / cam_s for s in meter.cpu}  # CPU ms per second of camera time
    wall_s = {s: 1e3 * sum(v) / cam_s for s, v in meter.wall.items()}
    other_cpu, other_wall = sum(cpu.get(s, 0.0) for s in NON_ENCODER), sum(wall_s.get(s, 0.0) for s in NON_ENCODER)
    led = video.ledger()
    metrics = {
        "frames": float(cam_frames),
        "steps": float(len(meter.wall["encoder"])),
        "triggers": float(n_trig),
        "camera_fps": cam_frames / wall,
        "encoder_cpu_ms_s": cpu["encoder"],
        "other_cpu_ms_s": other_cpu,
        "decode_cpu_ms_s": cpu["decode"],
        "video_cpu_ms_s": cpu["video_out"],
        "analysis_cpu_ms_s": cpu["analysis"],
        "ratio_cpu": other_cpu / cpu["encoder"],
        "ratio_cpu_with_decode": (other_cpu + cpu["decode"]) / cpu["encoder"],
        "ratio_wall": other_wall / wall_s["encoder"],
        "video_cpu_ms_frame": 1e3 * meter.cpu["video_out"] / cam_frames,
        "uplink_kbit_s": 8e-3 * sink.bytes / cam_s,
        "live_frames": float(led.live),
        "peak_rss_mb": peak_rss_mb(),
        "fps": cam_frames / wall,
    }
    stages = {s: summarize(v) for s, v in meter.wall.items()}
    stages.update({s: summarize(v) for s, v in timings.items()})
    label = f"daemon loop: {enc.label} + dis-fast + GRU {spec.mode}, analysis {spec.rate_hz:g} Hz of a 30 FPS camera"
    notes = (
        f"per second of camera time: encoder {cpu['encoder']:.0f} ms CPU; besides it video out "
        f"{cpu['video_out']:.0f}, analysis (flow + GRU + extractor) {cpu['analysis']:.0f}, MAVLink "
        f"{cpu.get('mavlink_encode', 0.0):.1f}, announce {cpu.get('announce', 0.0):.1f}; capture decode "
        f"{cpu['decode']:.0f} ms CPU",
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
