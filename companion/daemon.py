"""The vehicle daemon: camera -> engine -> triggers -> MAVLink, event log, uplink, clips.

Lifecycle ``startup -> loop -> shutdown``. Start-up opens the state directory and event log,
loads the models (``Engine.from_config``), starts the camera thread, opens the MAVLink link and
waits up to ``wait_vehicle_s`` for the vehicle (without one it runs on flow alone and says so),
starts the clip server, then sends ``READY=1``. The loop takes camera frames from the bounded
queue one by one, feeds every frame to the video output and the analysis-rate frames to the
engine, announces triggers (event log fsynced first) and pings the systemd watchdog only while
frames are processed. A stop event (set by SIGTERM/SIGINT, or by the caller) ends the loop
after the frame in flight; shut-down stops the camera, writes pending clips, closes the stream,
the log and the link, and is bounded by ``shutdown_timeout_s`` when run from the CLI.

In-process use (tests, the loopback demo)::

    stop = threading.Event()
    rc = Daemon(load_config("config/default.toml")).run(stop)   # returns 0 when stopped
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any

from companion.analysis_worker import AnalysisWorker
from companion.announce import Announcer
from companion.camera import OPEN_TIMEOUT_S, Camera, FrameSource, classify
from companion.config import Config
from companion.engine import Engine
from companion.errors import UserError
from companion.eventlog import EventLog, EventRecord
from companion.mavlink import messages
from companion.mavlink.camera import CameraComponent, Storage, StreamInfo
from companion.mavlink.commands import CommandHandler, stream_requests
from companion.mavlink.link import MavLink, check_connection
from companion.mavlink.signing import load_key
from companion.mavlink.telemetry import TELEMETRY_DIMS, AttitudeBuffer
from companion.sdnotify import Notifier
from companion.surprise.extractor import Trigger
from companion.uplink.http import ClipServer, read_token
from companion.uplink.rtp import sdp_text
from companion.uplink.video_out import VideoOut
from companion.video import RateGate

log = logging.getLogger(__name__)

WATCHDOG_PERIOD_S = 1.0  # at most; half of $WATCHDOG_USEC when that is shorter
SECOND_SIGNAL_MIN_S = 0.5  # a repeat of the first signal within this is the same request
STUCK_STEP_S = 30.0  # an analysis step running longer than this stops the watchdog pings


def state_dir(cfg: Config) -> Path:
    d = cfg.state.dir or os.environ.get("STATE_DIRECTORY", "").split(":")[0] or "state"
    return Path(d).expanduser()


class Daemon:
    def __init__(self, cfg: Config, frame_source: FrameSource | None = None) -> None:
        self.cfg = cfg
        self._mono0 = time.monotonic()
        self._wall0 = time.time()
        self._source_override = frame_source
        self.stop_event = threading.Event()
        self._first_signal_t: float | None = None
        self.notifier = Notifier()
        self.att = AttitudeBuffer(cfg.mavlink.rate_scale_rad_s)
        self._att_lock = threading.Lock()
        self.camera: FrameSource | None = None
        self.link: MavLink | None = None
        self.camera_component: CameraComponent | None = None  # MAVLink camera protocol
        self.server: ClipServer | None = None
        self.video: VideoOut | None = None
        self.events: EventLog | None = None
        self.engine: Engine | None = None
        self.worker: AnalysisWorker | None = None
        self.frames = 0
        self.steps = 0
        self._last_result: Any = None

    # ------------------------------------------------------------------ clock
    def clock(self) -> float:
        """Seconds since the daemon started (camera, telemetry and event times)."""
        return time.monotonic() - self._mono0

    def time_boot_ms(self) -> int:
        return int(self.clock() * 1000)

    def send(self, msg: Any) -> None:
        if self.link is not None:
            self.link.send(msg)

    # ------------------------------------------------------------------ signals
    def handle_signal(self, signum: int, _frame: Any = None) -> None:
        """First SIGTERM/SIGINT: stop after the step in flight. A second one (at least
        ``SECOND_SIGNAL_MIN_S`` later; tools like timeout(1) deliver one signal twice): exit now."""
        now = time.monotonic()
        if self._first_signal_t is None:
            self._first_signal_t = now
            log.info("signal %d: shutting down", signum)
            self.stop_event.set()
            return
        if now - self._first_signal_t < SECOND_SIGNAL_MIN_S:
            return
        log.error("second signal %d: forcing exit", signum)
        os._exit(1)

    # ------------------------------------------------------------------ lifecycle
    def run(self, stop: threading.Event | None = None) -> int:
        if stop is not None:
            self.stop_event = stop
        try:
            self.startup()
            self.loop()
        finally:
            self.shutdown()
        return 0

    def startup(self) -> None:
        cfg = self.cfg
        # cheap checks first: a typo fails before the models load
        if cfg.mavlink.enabled:
            check_connection(cfg.mavlink.connection)
            if cfg.mavlink.signing_key_file:
                load_key(cfg.mavlink.signing_key_file)
        if self._source_override is None:
            classify(cfg.camera.source)
        c = cfg.clips
        token = read_token(c.http_token, c.http_token_file) if c.enabled and c.http_enabled else ""
        sdir = state_dir(cfg)
        try:
            sdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"[state].dir {sdir}: cannot be created ({exc.strerror})") from None
        self.state_dir = sdir
        self.events = EventLog(sdir / cfg.state.event_log, exclusive=True)
        log.info("state directory %s; event log continues at #%d", sdir, self.events.next_seq)
        telemetry = cfg.mavlink.enabled and cfg.mavlink.telemetry
        # naive "auto" is off here: the daemon announces the compensated signal only
        self.engine = Engine.from_config(cfg, TELEMETRY_DIMS if telemetry else 0, naive_default=False)
        log.info("models loaded: encoder %s, motion %s, telemetry cue %s", cfg.models.encoder,
                 cfg.models.motion, "on" if telemetry else "off")
        self.gate = RateGate(cfg.analysis.rate_hz)
        self.sdp_path = Path(cfg.uplink.sdp_path) if cfg.uplink.sdp_path else sdir / "uplink.sdp"
        if cfg.uplink.enabled:  # known before the first frame: receivers can start now
            self.sdp_path.parent.mkdir(parents=True, exist_ok=True)
            self.sdp_path.write_text(sdp_text(cfg.uplink.host, cfg.uplink.port), encoding="ascii")
        self.camera = self._source_override or Camera(cfg.camera, self.clock)
        block = cfg.analysis.when_behind == "wait" or not getattr(self.camera, "realtime", True)
        self.worker = AnalysisWorker(self.engine, self._telemetry_at, block=block, overlap=cfg.analysis.overlap)
        self.worker.start()
        self.camera.start()
        if cfg.mavlink.enabled:
            self._start_link()
        else:
            log.warning("MAVLink disabled: running on flow alone, triggers go to the event log only")
        if c.enabled and c.http_enabled:
            self.server = ClipServer(sdir / c.dir, c.http_bind, c.http_port, c.url_host, token,
                                     c.http_max_connections, c.http_timeout_s)
            self.server.start()
        self.announcer = Announcer(self.events, self.send,
                                   self._send_capture if self.camera_component is not None else None)
        self.notifier.ready(self.status_text())
        log.info("ready")

    def _start_link(self) -> None:
        m = self.cfg.mavlink
        link = MavLink(m, self.clock)
        self.link = link
        handler = CommandHandler(self.events, lambda: (link.system_id, link.component_id), self.time_boot_ms)
        link.on("COMMAND_LONG", lambda msg, t: [link.send(x) for x in handler.handle(msg)])
        if m.camera_component_id:
            cam = CameraComponent(self.events, lambda: (link.system_id, m.camera_component_id),
                                  self.time_boot_ms, self._stream_info, self._storage)
            self.camera_component = cam
            link.on("COMMAND_LONG", lambda msg, t: [link.send_as(x, m.camera_component_id)
                                                    for x in cam.handle(msg)])
        link.on("ATTITUDE", self._on_attitude)
        link.on("GLOBAL_POSITION_INT", self._on_position)
        rates = {"ATTITUDE": m.attitude_hz, "GLOBAL_POSITION_INT": m.position_hz, "SERVO_OUTPUT_RAW": m.servo_hz}
        link.on_vehicle_up(lambda: [link.send(x) for x in stream_requests(
            link.vehicle_sysid or 1, link.vehicle_compid or 1, rates)])
        link.start()
        if link.wait_vehicle(m.wait_vehicle_s, self.stop_event):
            log.info("vehicle link up (system %s)", link.vehicle_sysid)
        else:
            log.warning("no vehicle heartbeat on %s within %.1f s: running on flow alone "
                        "(telemetry cue zeros) until one appears", m.connection, m.wait_vehicle_s)

    def _stream_info(self) -> StreamInfo | None:
        """The live uplink as the camera component announces it (None: no uplink)."""
        u = self.cfg.uplink
        if not u.enabled:
            return None
        sender = self.video.sender if self.video is not None else None
        w, h = (sender.width, sender.height) if sender is not None else (u.width, u.height)
        fps = self.video.fps if self.video is not None else self.cfg.camera.fps
        return StreamInfo(u.port, w, h, fps, u.bitrate)

    def _storage(self) -> Storage:
        try:
            du = shutil.disk_usage(self.state_dir)
        except OSError:
            return Storage(0.0, 0.0, 0.0)
        mib = 1024.0 * 1024.0
        return Storage(du.total / mib, du.used / mib, du.free / mib)

    def _send_capture(self, rec: EventRecord) -> None:
        assert self.link is not None and self.camera_component is not None
        for msg in self.camera_component.captured(rec):
            self.link.send_as(msg, self.cfg.mavlink.camera_component_id)

    def _on_attitude(self, msg: Any, t: float) -> None:
        with self._att_lock:
            self.att.push_attitude(t, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)

    def _telemetry_at(self, t_s: float) -> Any:
        if not self.engine.telemetry_dims:
            return None
        with self._att_lock:
            return self.att.cue(t_s).values

    def _on_position(self, msg: Any, t: float) -> None:
        with self._att_lock:
            self.att.push_position(t, msg.lat, msg.lon, msg.alt, msg.relative_alt)

    def loop(self) -> None:
        cfg = self.cfg
        assert self.camera is not None
        last_frame_t = self.clock()
        stalled = False
        next_status = next_log = next_wd = next_cam_hb = 0.0
        fps_mark, fps_frames, self.fps = self.clock(), 0, 0.0
        wd_period = min(WATCHDOG_PERIOD_S, self.notifier.watchdog_interval_s() or WATCHDOG_PERIOD_S)
        while not self.stop_event.is_set():
            self.camera.check()
            self.worker.check()
            self._take_results()
            if self.link is not None:
                self.link.check()
            for kind, text in self.camera.events():
                if kind == "drop":
                    self.send(messages.warning(f"DINO camera: {text}"))
                else:
                    self.send(messages.statustext(f"DINO camera: {text}", messages.mav.MAV_SEVERITY_INFO))
            frame = self.camera.get(0.1)
            now = self.clock()
            if frame is None:
                if self.camera.finished:
                    log.info("camera source ended: finishing the analysis and stopping")
                    self.worker.drain(max(60.0, cfg.state.shutdown_timeout_s))
                    self.worker.check()
                    self._take_results()
                    break
                if not stalled and now - last_frame_t > cfg.camera.stall_timeout_s:
                    stalled = True
                    log.warning("camera stalled: no frame for %.1f s", now - last_frame_t)
                    self.send(messages.warning("DINO camera stalled"))
            else:
                if stalled:
                    log.info("camera frames flowing again")
                    stalled = False
                last_frame_t = now
                self.process(frame.index, frame.t_s, frame.rgb)
                fps_frames += 1
                if now >= next_wd and self.worker.busy_for() < STUCK_STEP_S:  # only while frames flow
                    next_wd = now + wd_period
                    self.notifier.watchdog()
            if now - fps_mark >= 1.0:
                self.fps, fps_mark, fps_frames = fps_frames / (now - fps_mark), now, 0
            if self.camera_component is not None and now >= next_cam_hb:
                next_cam_hb = now + 1.0 / cfg.mavlink.heartbeat_hz
                self.link.send_as(self.camera_component.heartbeat(), cfg.mavlink.camera_component_id)
            if now >= next_status:
                next_status = now + 1.0 / cfg.mavlink.status_hz
                self._periodic_status()
            if cfg.logging.status_interval_s and now >= next_log:
                next_log = now + cfg.logging.status_interval_s
                log.info("status: %s", self.status_text())

    def process(self, index: int, t_s: float, rgb: Any) -> None:
        """One camera frame: video out for every frame, the engine at the analysis rate."""
        cfg = self.cfg
        if self.video is None:
            fps = getattr(self.camera, "fps", 0.0) or cfg.camera.fps or 30.0
            self.video = VideoOut(cfg.uplink, cfg.clips, self.state_dir / cfg.clips.dir, self.sdp_path, fps,
                                  on_clip=self.events.mark_clip)
        self.video.frame(index, t_s, rgb)
        self.frames += 1
        if self.gate.accept(t_s):
            self.worker.submit(t_s, rgb)

    def _take_results(self) -> None:
        """Results of finished analysis steps: SURPRISE out, triggers announced, in order."""
        for res in self.worker.results():
            self.steps += 1
            self._last_result = res
            every = self.cfg.mavlink.surprise_every
            if every and res.index % every == 0:
                self.send(messages.named_value_float("SURPRISE", res.s_comp, int(res.t_s * 1000)))
            for trig in res.triggers:
                self._trigger(trig, res.t_s)

    def _trigger(self, trig: Trigger, confirmed_t: float) -> None:
        assert self.events is not None and self.video is not None
        seq = self.events.next_seq
        clip = self.video.trigger(seq, trig.t_s)
        url = self.server.url_for(clip.name) if (self.server and clip) else ""
        with self._att_lock:
            q = self.att.quaternion(trig.t_s)
            pos = self.att.position_at(trig.t_s)
        rec = EventRecord(
            seq=seq, t_s=trig.t_s, time_boot_ms=int(trig.t_s * 1000),
            time_utc_us=int((self._wall0 + trig.t_s) * 1e6), score=trig.score, raw=trig.raw,
            threshold=trig.threshold, sample_index=trig.index, confirmed_t_s=confirmed_t,
            lat=pos.lat if pos else None, lon=pos.lon if pos else None,
            alt_mm=pos.alt_mm if pos else None, relative_alt_mm=pos.relative_alt_mm if pos else None,
            q=q, clip=str(clip) if clip else "", file_url=url,
        )
        self.announcer.announce(rec)

    def _periodic_status(self) -> None:
        t_ms = self.time_boot_ms()
        res = self._last_result
        if res is not None:
            thr = res.threshold if math.isfinite(res.threshold) else float("nan")
            self.send(messages.named_value_float("SURP_THR", thr, t_ms))
        if self.video is not None:
            self.send(messages.named_value_float("BSR", self.video.ledger().bsr, t_ms))
        self.notifier.status(self.status_text())

    def status_text(self) -> str:
        led = self.video.ledger() if self.video is not None else None
        link = self.link.state if self.link is not None else "disabled"
        n = self.events.count if self.events is not None else 0
        bsr = f"{led.bsr:.3f}" if led else "-"
        skipped = self.worker.skipped if self.worker is not None else 0
        # mav_drop: MAVLink input dropped (bad / foreign / junk / ..., companion/mavlink/guard.py)
        mav_drop = f" mav_drop={self.link.drop_summary()}" if self.link is not None else ""
        return (f"fps={getattr(self, 'fps', 0.0):.1f} triggers={n} bsr={bsr} link={link} "
                f"analysed={self.steps} skipped={skipped}{mav_drop}")

    def shutdown(self) -> None:
        """Bounded: the joins below take at most 0.8 x shutdown_timeout_s plus writing clips."""
        self.notifier.stopping()
        t0 = time.monotonic()
        timeout = self.cfg.state.shutdown_timeout_s
        if self.camera is not None:
            # a network read/open blocks at most stall_timeout_s / OPEN_TIMEOUT_S: wait for it,
            # so no thread is left inside the capture library when the process exits
            self.camera.stop(min(OPEN_TIMEOUT_S + 1.0, 0.4 * timeout))
        try:
            if self.worker is not None:
                self.worker.stop(0.3 * timeout)  # the step in flight finishes ...
                self._take_results()  # ... and its triggers are logged and announced
            if self.video is not None:
                self.video.close()
                led = self.video.ledger()
                log.info("uplink ledger: captured %d, live %d, clip %d, BSR %.3f",
                         led.captured, led.live, led.clip, led.bsr)
        finally:
            if self.events is not None:
                self.events.close()
            if self.link is not None:
                self.send(messages.statustext("DINO companion stopping", messages.mav.MAV_SEVERITY_INFO))
                self.link.stop(min(1.0, 0.1 * timeout))
            if self.server is not None:
                self.server.stop()
        log.info("stopped in %.2f s", time.monotonic() - t0)


def run(cfg: Config) -> int:
    """Run the daemon in the main thread with SIGTERM/SIGINT handlers; shut-down is bounded."""
    daemon = Daemon(cfg)
    old = {s: signal.signal(s, daemon.handle_signal) for s in (signal.SIGTERM, signal.SIGINT)}

    def _overrun() -> None:
        log.error("shutdown took longer than %.1f s: forcing exit", cfg.state.shutdown_timeout_s)
        os._exit(1)

    timer = threading.Timer(cfg.state.shutdown_timeout_s, _overrun)
    timer.daemon = True

    def arm() -> None:
        daemon.stop_event.wait()
        timer.start()

    threading.Thread(target=arm, name="shutdown-bound", daemon=True).start()
    try:
        return daemon.run(daemon.stop_event)
    finally:
        timer.cancel()
        for s, h in old.items():
            signal.signal(s, h)
