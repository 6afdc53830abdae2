"""The vehicle daemon: camera -> engine -> triggers -> MAVLink, event log, uplink, clips.

Constructing a :class:`Daemon` assembles its parts in one place (:func:`assemble`: state
directory and event log, the models, camera, analysis worker, vehicle link, clip server, trigger
announcer, bundled as :class:`~dino_explorer.companion.services.Services`); nothing runs yet. :meth:`run`
is ``start -> loop -> stop``: start-up starts the threads and waits up to ``wait_vehicle_s`` for
the vehicle (without one it runs on flow alone and says so), then sends ``READY=1``. The loop
takes camera frames from the bounded queue one by one, feeds every frame to the video output
and the analysis-rate frames to the engine, announces triggers (event log fsynced first,
:mod:`dino_explorer.companion.announce`) and pings the systemd watchdog only while frames are processed. A
stop event (set by SIGTERM/SIGINT through :class:`~dino_explorer.companion.stop_signals.SignalCapture`, or
by the caller) ends the loop after the frame in flight; the services then stop in order
(:meth:`Services.stop <dino_explorer.companion.services.Services.stop>`), bounded by ``shutdown_timeout_s``
when run from the CLI. A daemon runs once.

In-process use (tests, the loopback demo)::

    stop = threading.Event()
    rc = Daemon(load_config("config/default.toml")).run(stop)   # returns 0 when stopped
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from dino_explorer.companion.analysis_worker import AnalysisWorker
from dino_explorer.companion.announce import Announcer
from dino_explorer.companion.camera import Camera, FrameSource, classify
from dino_explorer.companion.config import Config
from dino_explorer.companion.engine import Engine, StepResult
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.mavlink import messages
from dino_explorer.companion.mavlink.link import check_connection
from dino_explorer.companion.mavlink.signing import load_key
from dino_explorer.companion.mavlink.telemetry import TELEMETRY_DIMS
from dino_explorer.companion.mavlink.vehicle import NoVehicle, Vehicle, VehicleLink, VehicleState
from dino_explorer.companion.operator.feed import OperatorFeed
from dino_explorer.companion.operator.routes import OperatorRoutes
from dino_explorer.companion.operator.thumbs import FrameRing, marked_jpeg
from dino_explorer.companion.sdnotify import Notifier
from dino_explorer.companion.services import Clock, NoClipServer, Services, VideoPath, state_dir, storage_of
from dino_explorer.companion.stop_signals import SignalCapture
from dino_explorer.companion.surprise.where import Where
from dino_explorer.companion.uplink.http import ClipServer, read_token
from dino_explorer.companion.uplink.policy import Ledger
from dino_explorer.companion.uplink.rtp import write_sdp
from dino_explorer.companion.uplink.segments import finish_interrupted

log = logging.getLogger(__name__)

WATCHDOG_PERIOD_S = 1.0  # at most; half of $WATCHDOG_USEC when that is shorter
STUCK_STEP_S = 30.0  # an analysis step running longer than this stops the watchdog pings


def assemble(cfg: Config, clock: Clock, frame_source: FrameSource | None = None) -> Services:
    """Every part of the daemon from the typed config, in one place; nothing is started."""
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
    # clips a crash left as durable segments: finished under the log's lock, before it settles which exist
    recover = (lambda: finish_interrupted(sdir / c.dir)) if c.enabled else None
    with contextlib.ExitStack() as opened:  # closed again only if a later part fails
        events = EventLog(sdir / cfg.state.event_log, exclusive=True, recover=recover)
        opened.callback(events.close)
        log.info("state directory %s; event log continues at #%d", sdir, events.next_seq)
        telemetry = cfg.mavlink.enabled and cfg.mavlink.telemetry
        # no baselines: the daemon announces the configured detector's triggers only
        engine = Engine.from_config(cfg, TELEMETRY_DIMS if telemetry else 0)
        log.info(
            "models loaded: encoder %s, motion %s, telemetry cue %s",
            cfg.models.encoder,
            cfg.models.motion,
            "on" if telemetry else "off",
        )
        sdp_path = Path(cfg.uplink.sdp_path) if cfg.uplink.sdp_path else sdir / "uplink.sdp"
        if cfg.uplink.enabled:  # known before the first frame: receivers can start now
            write_sdp(sdp_path, cfg.uplink.host, cfg.uplink.port)
        camera = frame_source or Camera(cfg.camera, clock)
        state = VehicleState(cfg.mavlink.rate_scale_rad_s)

        def telemetry_at(t_s: float) -> np.ndarray | None:
            return state.cue(t_s) if engine.telemetry_dims else None

        block = cfg.analysis.when_behind == "wait" or not camera.realtime
        worker = AnalysisWorker(engine, telemetry_at, block=block, overlap=cfg.analysis.overlap)
        info: dict[str, str] = {
            "encoder": cfg.models.encoder,
            "motion": cfg.models.motion,
            "score": cfg.surprise.detector,
        }
        feed = OperatorFeed(events, sdir / c.dir, info)
        server: ClipServer | NoClipServer = NoClipServer()
        if serve:
            routes = OperatorRoutes(feed, c.http_max_connections).routes()  # the operator page on the clip port
            server = ClipServer(
                sdir / c.dir,
                c.http_bind,
                c.http_port,
                c.url_host,
                token,
                c.http_max_connections,
                c.http_timeout_s,
                routes,
                max_per_client=c.http_max_per_client,
            )
            opened.callback(server.stop)
        video = VideoPath(cfg, sdir / c.dir, sdp_path, camera, events, server.url_for)
        vehicle: Vehicle = (
            VehicleLink(cfg.mavlink, clock, events, state, video.stream_info, lambda: storage_of(sdir))
            if cfg.mavlink.enabled
            else NoVehicle()
        )
        announcer = Announcer(events, vehicle.send, vehicle.send_capture, video.open_event, state.pose, clock.wall0)
        services = Services(
            cfg,
            clock,
            sdir,
            events,
            engine,
            camera,
            worker,
            state,
            vehicle,
            video,
            server,
            announcer,
            feed,
            FrameRing(),
        )
        opened.pop_all()
    return services


class Daemon:
    def __init__(self, cfg: Config, frame_source: FrameSource | None = None, clock: Clock | None = None) -> None:
        """``clock``: the daemon's clock, when a source built beforehand stamps frames with it."""
        self.cfg = cfg
        self.clock = clock if clock is not None else Clock()
        self.stop_event = threading.Event()
        self.notifier = Notifier()
        self.services = assemble(cfg, self.clock, frame_source)
        self.frames = 0
        self.steps = 0
        self.fps = 0.0
        self.last_result: StepResult | None = None  # None until the first analysis step
        # the regions of the last steps: a trigger is confirmed a step or more after its own
        self._stalled = False  # no camera frame for [camera] stall_timeout_s
        self._wheres: deque[tuple[int, Where | None]] = deque(maxlen=16)

    def time_boot_ms(self) -> int:
        return self.clock.time_boot_ms()

    # ------------------------------------------------------------------ lifecycle
    def run(self, stop: threading.Event | None = None) -> int:
        if stop is not None:
            self.stop_event = stop
        try:
            self.services.start(self.stop_event)
            self.notifier.ready(self.status_text())
            log.info("ready")
            self.loop()
        finally:
            self.notifier.stopping()
            t0 = time.monotonic()
            self.services.stop(self.cfg.state.shutdown_timeout_s, flush=self._take_results)
            log.info("stopped in %.2f s", time.monotonic() - t0)
        return 0

    def loop(self) -> None:
        cfg, svc = self.cfg, self.services
        camera, worker, vehicle = svc.camera, svc.worker, svc.vehicle
        last_frame_t = self.clock()
        self._stalled = False
        next_status = next_log = next_wd = 0.0
        fps_mark, fps_frames = self.clock(), 0
        wd_period = min(WATCHDOG_PERIOD_S, self.notifier.watchdog_interval_s() or WATCHDOG_PERIOD_S)
        while not self.stop_event.is_set():
            camera.check()
            worker.check()
            self._take_results()
            vehicle.check()
            for kind, text in camera.events():
                if kind == "drop":
                    vehicle.send(messages.warning(f"DINO camera: {text}"))
                else:
                    vehicle.send(messages.statustext(f"DINO camera: {text}", messages.mav.MAV_SEVERITY_INFO))
            frame = camera.get(0.1)
            now = self.clock()
            if frame is None:
                if camera.finished:
                    log.info("camera source ended: finishing the analysis and stopping")
                    worker.drain(max(60.0, cfg.state.shutdown_timeout_s))
                    worker.check()
                    self._take_results()
                    break
                if not self._stalled and now - last_frame_t > cfg.camera.stall_timeout_s:
                    self._stalled = True
                    log.warning("camera stalled: no frame for %.1f s", now - last_frame_t)
                    vehicle.send(messages.warning("DINO camera stalled"))
            else:
                if self._stalled:
                    log.info("camera frames flowing again")
                    self._stalled = False
                last_frame_t = now
                self.process(frame.index, frame.t_s, frame.rgb)
                fps_frames += 1
                if now >= next_wd and worker.busy_for() < STUCK_STEP_S:  # only while frames flow
                    next_wd = now + wd_period
                    self.notifier.watchdog()
            if now - fps_mark >= 1.0:
                self.fps, fps_mark, fps_frames = fps_frames / (now - fps_mark), now, 0
            vehicle.tick(now)
            if now >= next_status:
                next_status = now + 1.0 / cfg.mavlink.status_hz
                self._periodic_status()
            if cfg.logging.status_interval_s and now >= next_log:
                next_log = now + cfg.logging.status_interval_s
                log.info("status: %s", self.status_text())

    def process(self, index: int, t_s: float, rgb: np.ndarray) -> None:
        """One camera frame: video out for every frame, the engine at the analysis rate."""
        svc = self.services
        svc.video.frame(index, t_s, rgb)
        self.frames += 1
        if svc.gate.accept(t_s):
            svc.frames.add(t_s, rgb)  # kept small for the trigger's thumbnail
            svc.worker.submit(t_s, rgb)

    def _take_results(self) -> None:
        """Results of finished analysis steps: SURPRISE out, triggers announced, in order."""
        svc = self.services
        for res in svc.worker.results():
            self.steps += 1
            self.last_result = res
            every = self.cfg.mavlink.surprise_every
            if every and res.index % every == 0:
                svc.vehicle.send(messages.named_value_float("SURPRISE", res.s_comp, int(res.t_s * 1000)))
            self._wheres.append((res.index, res.where))
            svc.operator.step(res.index, res.t_s, res.s_comp, res.smoothed, res.threshold)
            for trig in res.triggers:
                where = next((w for i, w in self._wheres if i == trig.index), None)
                rec = svc.announcer.trigger(trig, res.t_s, where)
                frame = svc.frames.get(trig.t_s)
                svc.operator.trigger(rec, marked_jpeg(frame, where) if frame is not None else None)

    def _periodic_status(self) -> None:
        t_ms = self.time_boot_ms()
        send = self.services.vehicle.send
        res = self.last_result
        if res is not None:
            thr = res.threshold if math.isfinite(res.threshold) else float("nan")
            send(messages.named_value_float("SURP_THR", thr, t_ms))
        led = self.services.video.ledger()
        if led is not None:
            send(messages.named_value_float("BSR", led.bsr, t_ms))
        self.notifier.status(self.status_text())
        self._operator_status(led)

    def _operator_status(self, led: Ledger | None) -> None:
        """The operator page's status line, and the captures it asked to resend (its one action)."""
        svc = self.services
        svc.operator.status(
            link=svc.vehicle.state,
            fps=self.fps,
            camera="stalled" if self._stalled else "ok",
            analysed=self.steps,
            skipped=svc.worker.skipped,
            bsr=led.bsr if led is not None else None,
        )
        for seq in svc.operator.take_resend():
            rec = svc.events.get(seq)
            if rec is not None:
                svc.vehicle.send_capture(rec)

    def status_text(self) -> str:
        svc = self.services
        led = svc.video.ledger()
        bsr = f"{led.bsr:.3f}" if led else "-"
        # mav_drop: MAVLink input dropped (bad / foreign / junk / ..., dino_explorer/companion/mavlink/guard.py)
        drops = svc.vehicle.drop_summary()
        mav_drop = f" mav_drop={drops}" if drops is not None else ""
        return (
            f"fps={self.fps:.1f} triggers={svc.events.count} bsr={bsr} link={svc.vehicle.state} "
            f"analysed={self.steps} skipped={svc.worker.skipped}{mav_drop}"
        )


def run(cfg: Config) -> int:
    """Run the daemon in the main thread with SIGTERM/SIGINT captured; shut-down is bounded."""
    with SignalCapture() as sig:

        def _overrun() -> None:
            log.error("shutdown took longer than %.1f s: forcing exit", cfg.state.shutdown_timeout_s)
            os._exit(1)

        timer = threading.Timer(cfg.state.shutdown_timeout_s, _overrun)
        timer.daemon = True

        def arm() -> None:
            sig.stop.wait()
            if sig.signum:  # logged here, not in the handler (see dino_explorer/companion/stop_signals.py)
                log.info("signal %d: shutting down", sig.signum)
            timer.start()

        threading.Thread(target=arm, name="shutdown-bound", daemon=True).start()
        try:
            return Daemon(cfg).run(sig.stop)
        finally:
            timer.cancel()
