"""The daemon's parts, assembled in one place and started and stopped as one.

:meth:`Services.assemble` builds every part from the typed config, cheap checks first (a typo in
the MAVLink connection, a missing signing key or camera file fails before the models load), and
closes what it had opened when a later part fails. Nothing runs yet: :meth:`Services.start`
starts the threads (analysis, camera, MAVLink I/O, clip server) and waits for the vehicle;
:meth:`Services.stop` stops them in the order that loses nothing -- camera, then the analysis
step in flight, then ``flush`` (the daemon announces the last triggers), the video output
(pending clips), the event log, the link, the clip server -- every step runs even when one
before it raised, each join bounded by a share of ``[state] shutdown_timeout_s``, and the first
error is re-raised. Parts turned off in the config are null objects (:class:`NoVehicle`,
:class:`NoClipServer`), so every field holds a working part.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from companion.analysis_worker import AnalysisWorker
from companion.announce import Announcer
from companion.camera import OPEN_TIMEOUT_S, Camera, FrameSource, classify
from companion.config import Config
from companion.engine import Engine
from companion.errors import UserError
from companion.eventlog import EventLog
from companion.mavlink.camera import Storage, StreamInfo
from companion.mavlink.link import check_connection
from companion.mavlink.signing import load_key
from companion.mavlink.telemetry import TELEMETRY_DIMS
from companion.mavlink.vehicle import NoVehicle, Vehicle, VehicleLink, VehicleState
from companion.uplink.http import ClipServer, read_token
from companion.uplink.policy import Ledger
from companion.uplink.rtp import sdp_text
from companion.uplink.video_out import VideoOut
from companion.video import RateGate

log = logging.getLogger(__name__)


class Clock:
    """The daemon's clock: seconds since it started (camera, telemetry and event times)."""

    def __init__(self) -> None:
        self.mono0 = time.monotonic()
        self.wall0 = time.time()  # wall-clock time of daemon time 0 (event records' UTC)

    def __call__(self) -> float:
        return time.monotonic() - self.mono0

    def time_boot_ms(self) -> int:
        return int(self() * 1000)


def state_dir(cfg: Config) -> Path:
    d = cfg.state.dir or os.environ.get("STATE_DIRECTORY", "").split(":")[0] or "state"
    return Path(d).expanduser()


def storage_of(path: Path) -> Storage:
    """The file system holding ``path``, for the camera component's STORAGE_INFORMATION."""
    try:
        du = shutil.disk_usage(path)
    except OSError:
        return Storage(0.0, 0.0, 0.0)
    mib = 1024.0 * 1024.0
    return Storage(du.total / mib, du.used / mib, du.free / mib)


class VideoPath:
    """Every camera frame to the video output (ring, live uplink, clips). The output is built on
    the first frame: its rate is the source's, which a camera knows only once it has opened."""

    def __init__(
        self,
        cfg: Config,
        clips_dir: Path,
        sdp_path: Path,
        source: FrameSource,
        events: EventLog,
        url_for: Callable[[str], str],
    ) -> None:
        self.cfg, self.clips_dir, self.sdp_path = cfg, clips_dir, sdp_path
        self.source, self.events, self.url_for = source, events, url_for
        self.out: VideoOut | None = None  # None until the first frame

    def frame(self, index: int, t_s: float, rgb: np.ndarray) -> None:
        if self.out is None:
            fps = self.source.fps or self.cfg.camera.fps or 30.0
            self.out = VideoOut(
                self.cfg.uplink, self.cfg.clips, self.clips_dir, self.sdp_path, fps, on_clip=self.events.mark_clip
            )
        self.out.frame(index, t_s, rgb)

    def clip_for(self, seq: int, t_s: float) -> tuple[str, str]:
        """The clip that will hold trigger ``seq`` at ``t_s`` and its URL ("" for none)."""
        clip = self.out.trigger(seq, t_s) if self.out is not None else None
        return (str(clip), self.url_for(clip.name)) if clip else ("", "")

    def ledger(self) -> Ledger | None:
        return self.out.ledger() if self.out is not None else None

    def stream_info(self) -> StreamInfo | None:
        """The live uplink as the camera component announces it (None: no uplink)."""
        u = self.cfg.uplink
        if not u.enabled:
            return None
        sender = self.out.sender if self.out is not None else None
        w, h = (sender.width, sender.height) if sender is not None else (u.width, u.height)
        fps = self.out.fps if self.out is not None else self.cfg.camera.fps
        return StreamInfo(u.port, w, h, fps, u.bitrate)

    def close(self) -> None:
        if self.out is None:
            return
        self.out.close()
        led = self.out.ledger()
        log.info("uplink ledger: captured %d, live %d, clip %d, BSR %.3f", led.captured, led.live, led.clip, led.bsr)


class NoClipServer:
    """``[clips] enabled`` or ``http_enabled`` off: clips (if any) are not served."""

    def url_for(self, name: str) -> str:
        return ""

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass


class Services:
    def __init__(
        self,
        cfg: Config,
        clock: Clock,
        state_dir: Path,
        events: EventLog,
        engine: Engine,
        camera: FrameSource,
        worker: AnalysisWorker,
        vehicle_state: VehicleState,
        vehicle: Vehicle,
        video: VideoPath,
        server: ClipServer | NoClipServer,
        announcer: Announcer,
    ) -> None:
        self.cfg, self.clock, self.state_dir = cfg, clock, state_dir
        self.events, self.engine, self.camera, self.worker = events, engine, camera, worker
        self.vehicle_state, self.vehicle = vehicle_state, vehicle
        self.video, self.server, self.announcer = video, server, announcer
        self.gate = RateGate(cfg.analysis.rate_hz)  # which camera frames go to the engine

    @classmethod
    def assemble(cls, cfg: Config, clock: Clock, frame_source: FrameSource | None = None) -> Services:
        # cheap checks first: a typo fails before the models load
        if cfg.mavlink.enabled:
            check_connection(cfg.mavlink.connection)
            if cfg.mavlink.signing_key_file:
                load_key(cfg.mavlink.signing_key_file)
        if frame_source is None:
            classify(cfg.camera.source)
        c = cfg.clips
        serve = c.enabled and c.http_enabled
        token = read_token(c.http_token, c.http_token_file) if serve else ""
        sdir = state_dir(cfg)
        try:
            sdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"[state].dir {sdir}: cannot be created ({exc.strerror})") from None
        with contextlib.ExitStack() as opened:  # closed again only if a later part fails
            events = EventLog(sdir / cfg.state.event_log, exclusive=True)
            opened.callback(events.close)
            log.info("state directory %s; event log continues at #%d", sdir, events.next_seq)
            telemetry = cfg.mavlink.enabled and cfg.mavlink.telemetry
            # naive "auto" is off here: the daemon announces the compensated signal only
            engine = Engine.from_config(cfg, TELEMETRY_DIMS if telemetry else 0, naive_default=False)
            log.info(
                "models loaded: encoder %s, motion %s, telemetry cue %s",
                cfg.models.encoder,
                cfg.models.motion,
                "on" if telemetry else "off",
            )
            sdp_path = Path(cfg.uplink.sdp_path) if cfg.uplink.sdp_path else sdir / "uplink.sdp"
            if cfg.uplink.enabled:  # known before the first frame: receivers can start now
                sdp_path.parent.mkdir(parents=True, exist_ok=True)
                sdp_path.write_text(sdp_text(cfg.uplink.host, cfg.uplink.port), encoding="ascii")
            camera = frame_source or Camera(cfg.camera, clock)
            state = VehicleState(cfg.mavlink.rate_scale_rad_s)

            def telemetry_at(t_s: float) -> np.ndarray | None:
                return state.cue(t_s) if engine.telemetry_dims else None

            block = cfg.analysis.when_behind == "wait" or not camera.realtime
            worker = AnalysisWorker(engine, telemetry_at, block=block, overlap=cfg.analysis.overlap)
            server: ClipServer | NoClipServer = NoClipServer()
            if serve:
                server = ClipServer(
                    sdir / c.dir, c.http_bind, c.http_port, c.url_host, token, c.http_max_connections, c.http_timeout_s
                )
                opened.callback(server.stop)
            video = VideoPath(cfg, sdir / c.dir, sdp_path, camera, events, server.url_for)
            vehicle: Vehicle = (
                VehicleLink(cfg.mavlink, clock, events, state, video.stream_info, lambda: storage_of(sdir))
                if cfg.mavlink.enabled
                else NoVehicle()
            )
            announcer = Announcer(events, vehicle.send, vehicle.send_capture, video.clip_for, state.pose, clock.wall0)
            services = cls(cfg, clock, sdir, events, engine, camera, worker, state, vehicle, video, server, announcer)
            opened.pop_all()
        return services

    def start(self, stop: threading.Event) -> None:
        """Start the threads; waits up to ``[mavlink] wait_vehicle_s`` for the vehicle (or ``stop``)."""
        self.worker.start()
        self.camera.start()
        self.vehicle.start(stop)
        self.server.start()

    def stop(self, timeout_s: float, flush: Callable[[], None]) -> None:
        """Bounded: the joins take at most 0.8 x ``timeout_s``, plus writing the pending clips."""
        with contextlib.ExitStack() as steps:  # run last to first, each even if an earlier one raised
            steps.callback(self.server.stop)
            steps.callback(self.vehicle.stop, min(1.0, 0.1 * timeout_s))
            steps.callback(self.events.close)
            steps.callback(self.video.close)
            steps.callback(flush)  # ... and its triggers are logged and announced
            steps.callback(self.worker.stop, 0.3 * timeout_s)  # the step in flight finishes ...
            # a network read/open blocks at most stall_timeout_s / OPEN_TIMEOUT_S: wait for it,
            # so no thread is left inside the capture library when the process exits
            steps.callback(self.camera.stop, min(OPEN_TIMEOUT_S + 1.0, 0.4 * timeout_s))
