"""The daemon's parts as one bundle, started and stopped as one.

:class:`Services` holds every part, each complete: the daemon assembles them in one place
(:func:`dino_explorer.companion.daemon.assemble`, cheap checks first, closing what it opened when a later part
fails); nothing runs until :meth:`Services.start` starts the threads (analysis, camera, MAVLink
I/O, clip server) and waits for the vehicle. :meth:`Services.stop` stops them in the order that
loses nothing -- camera, then the analysis step in flight, then ``flush`` (the daemon announces
the last triggers), the video output (pending clips), the event log, the link, the clip server
-- every step runs even when one before it raised, each join bounded by a share of ``[state]
shutdown_timeout_s``, and the first error is re-raised. Parts turned off in the config are null
objects (:class:`~dino_explorer.companion.mavlink.vehicle.NoVehicle`, :class:`NoClipServer`), so every field
holds a working part.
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

from dino_explorer.companion.analysis_worker import AnalysisWorker
from dino_explorer.companion.announce import Announcer, EventClip
from dino_explorer.companion.camera import OPEN_TIMEOUT_S, FrameSource
from dino_explorer.companion.config import Config
from dino_explorer.companion.engine import Engine
from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.mavlink.camera import Storage, StreamInfo
from dino_explorer.companion.mavlink.vehicle import Vehicle, VehicleState
from dino_explorer.companion.operator.feed import OperatorFeed
from dino_explorer.companion.operator.thumbs import FrameRing
from dino_explorer.companion.uplink.http import ClipServer
from dino_explorer.companion.uplink.policy import Ledger
from dino_explorer.companion.uplink.video_out import VideoOut
from dino_explorer.companion.video import RateGate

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
                self.cfg.uplink,
                self.cfg.clips,
                self.clips_dir,
                self.sdp_path,
                fps,
                (rgb.shape[1], rgb.shape[0]),
                on_clip=self.events.mark_clip,
            )
        self.out.frame(index, t_s, rgb)

    def open_event(self, seq: int, t_s: float) -> EventClip:
        """Open trigger ``seq`` at ``t_s`` on the video side: the uplink sends every frame of
        ``[t_s - window_s, t_s + window_s]`` and the clip of that span is scheduled. Returns the
        clip and its URL (empty where none is written / served)."""
        clip = self.out.trigger(seq, t_s) if self.out is not None else None
        return EventClip(str(clip), self.url_for(clip.name)) if clip else EventClip()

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
        operator: OperatorFeed,
        frames: FrameRing,
    ) -> None:
        self.cfg, self.clock, self.state_dir = cfg, clock, state_dir
        self.events, self.engine, self.camera, self.worker = events, engine, camera, worker
        self.vehicle_state, self.vehicle = vehicle_state, vehicle
        self.video, self.server, self.announcer = video, server, announcer
        self.operator, self.frames = operator, frames  # the operator page's view (dino_explorer/companion/operator/)
        self.gate = RateGate(cfg.analysis.rate_hz)  # which camera frames go to the engine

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
            steps.callback(self.operator.close)  # its open WebSockets end before the server stops
            steps.callback(self.vehicle.stop, min(1.0, 0.1 * timeout_s))
            steps.callback(self.events.close)
            steps.callback(self.video.close)
            steps.callback(flush)  # ... and its triggers are logged and announced
            steps.callback(self.worker.stop, 0.3 * timeout_s)  # the step in flight finishes ...
            # a network read/open blocks at most stall_timeout_s / OPEN_TIMEOUT_S: wait for it,
            # so no thread is left inside the capture library when the process exits
            steps.callback(self.camera.stop, min(OPEN_TIMEOUT_S + 1.0, 0.4 * timeout_s))
