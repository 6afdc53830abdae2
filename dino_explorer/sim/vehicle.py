"""An ArduSub-like vehicle: MAVLink 2 autopilot, router and camera of one synthetic dive.

Lifecycle: :meth:`Vehicle.start` opens the links and renders the first frames ahead;
:meth:`Vehicle.run` serves telemetry, routes messages and (after :meth:`start_camera`) streams
the camera until the stop event is set or the dive is over (+ ``linger_s``); :meth:`close`
joins everything. The autopilot clock starts with the camera: frame ``i`` is on screen at
``time_boot_ms = 1000 * (camera_offset_s + i / fps)`` and ``ATTITUDE`` reports that frame's pose
with that time stamp.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dino_explorer.companion.errors import UserError
from dino_explorer.sim import telemetry
from dino_explorer.sim.camera_server import CameraServer, VideoFileSource, WorldSource
from dino_explorer.sim.mav import connect, drain, mavlink
from dino_explorer.sim.router import Decision, Link, Router

log = logging.getLogger(__name__)

POLL_S = 0.002
MAX_RATE_HZ = 100.0


@dataclass(frozen=True)
class VehicleConfig:
    gcs_url: str = "udpout:127.0.0.1:14550"
    companion_url: str = "udpin:127.0.0.1:14551"
    extra_gcs: tuple[tuple[str, int], ...] = ()
    seed: int = 0
    minutes: float = 1.5
    scenario: Path | None = None
    video: Path | None = None  # serve this pre-rendered dive instead of rendering live
    width: int = 640
    height: int = 360
    fps: float = 30.0
    video_host: str = "127.0.0.1"
    video_port: int = 5601
    sdp_path: Path | None = Path("sim_camera.sdp")
    video_bitrate: int = 4_000_000
    camera_delay_s: float = 0.0
    auto_camera: bool = True  # False: the caller starts the camera with start_camera()
    linger_s: float = 3.0
    drop_image_indices: tuple[int, ...] = ()  # fault injection: drop the first copy of these
    sysid: int = 1
    compid: int = 1
    origin: telemetry.Origin = telemetry.Origin()
    # False: camera only, no MAVLink (a real autopilot, e.g. ArduSub SITL, does the MAVLink)
    mavlink: bool = True

    def __post_init__(self) -> None:
        if not 0.05 <= self.minutes <= 240:
            raise UserError(f"--minutes {self.minutes} is out of range [0.05, 240]")
        if not 1 <= self.video_port <= 65535:
            raise UserError(f"--video-port {self.video_port} is out of range [1, 65535]")
        if self.camera_delay_s < 0 or self.linger_s < 0:
            raise UserError("--camera-delay and --linger must be >= 0 s")
        if self.video is not None and not Path(self.video).is_file():
            raise UserError(f"--video {self.video}: no such file")


@dataclass
class VehicleStats:
    messages_in: dict[str, int] = field(default_factory=dict)
    forwarded: int = 0
    dropped_image_indices: list[int] = field(default_factory=list)
    commands: dict[int, int] = field(default_factory=dict)
    camera_frames_sent: int = 0
    camera_frames_late: int = 0


class LinkSchedule:
    """Per-link message intervals (SET_MESSAGE_INTERVAL applies to the link it came on)."""

    def __init__(self) -> None:
        self.interval: dict[int, float | None] = {m: d for m, (_e, d) in telemetry.ENCODERS.items()}
        self.next_due: dict[int, float] = {}

    def set(self, msg_id: int, interval_us: float) -> None:
        if interval_us < 0:
            self.interval[msg_id] = None
        elif interval_us == 0:
            self.interval[msg_id] = telemetry.ENCODERS[msg_id][1]
        else:
            self.interval[msg_id] = max(interval_us / 1e6, 1.0 / MAX_RATE_HZ)
        self.next_due.pop(msg_id, None)

    def due(self, now: float) -> list[int]:
        out = []
        for m, iv in self.interval.items():
            if iv is None:
                continue
            nxt = self.next_due.get(m, now)
            if now >= nxt:
                out.append(m)
                # keep the cadence; after a stall, restart from now instead of bursting
                self.next_due[m] = nxt + iv if nxt + iv > now else now + iv
        return out


class Vehicle:
    def __init__(self, cfg: VehicleConfig, world: Any | None = None) -> None:
        self.cfg = cfg
        if world is None:
            from dino_explorer.sim.world import World, load_scenario

            world = World(
                seed=cfg.seed,
                minutes=cfg.minutes,
                scenario=load_scenario(cfg.scenario),
                width=cfg.width,
                height=cfg.height,
                fps=cfg.fps,
            )
        self.world = world
        self.fps = float(world.fps)
        self.n_frames = int(world.n_frames)
        self.stats = VehicleStats()
        self.links: list[Link] = []
        self.schedules: dict[str, LinkSchedule] = {}
        self.router: Router | None = None
        self.camera: CameraServer | None = None
        self.boot = 0.0
        self.camera_t0: float | None = None
        self._dropped_once: set[int] = set()
        self._dive_over_at: float | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        c = self.cfg
        if c.mavlink:
            self.links.append(Link("gcs", "gcs", connect(c.gcs_url, c.sysid, c.compid, "--mavlink")))
            self.links.append(
                Link("companion", "companion", connect(c.companion_url, c.sysid, c.compid, "--companion"))
            )
            for k, (host, port) in enumerate(c.extra_gcs):
                self.links.append(
                    Link(f"extra-gcs-{k}", "gcs", connect(f"udpout:{host}:{port}", c.sysid, c.compid, "--extra-gcs"))
                )
        self.schedules = {lk.name: LinkSchedule() for lk in self.links}
        self.router = Router(self.links, c.sysid, c.compid)
        source = VideoFileSource(c.video) if c.video else WorldSource(self.world)
        if source.n_frames < self.n_frames:
            log.warning("video %s has %d frames, the dive %d", c.video, source.n_frames, self.n_frames)
        self.camera = CameraServer(source, c.video_host, c.video_port, c.sdp_path, c.video_bitrate)
        self.camera.start_workers()
        self.camera.wait_prefilled()
        self.boot = time.monotonic()
        log.info(
            "vehicle up: %s, camera rtp://%s:%d (SDP %s), %d frames at %.1f FPS",
            f"GCS {c.gcs_url}, companion {c.companion_url}" if c.mavlink else "camera only (no MAVLink)",
            c.video_host,
            c.video_port,
            c.sdp_path,
            self.n_frames,
            self.fps,
        )

    def start_camera(self) -> None:
        assert self.camera is not None, "start() first"
        self.camera_t0 = time.monotonic()
        self.camera.go(self.camera_t0)
        log.info("camera streaming (t_boot %.3f s)", self.camera_t0 - self.boot)

    @property
    def camera_offset_s(self) -> float:
        """Boot time (s) at which frame 0 was sent; 0 before the camera started."""
        return 0.0 if self.camera_t0 is None else self.camera_t0 - self.boot

    def run(self, stop: threading.Event) -> VehicleStats:
        assert self.camera is not None, "start() first"
        started_camera_at = self.boot + self.cfg.camera_delay_s
        sent_status = False
        while not stop.is_set():
            now = time.monotonic()
            if self.camera_t0 is None and self.cfg.auto_camera and now >= started_camera_at:
                self.start_camera()
            if not sent_status:
                self._statustext(f"DINO-Explorer simulated ArduSub vehicle, seed {self.cfg.seed}")
                sent_status = True
            self.camera.check()
            self.poll(now)
            self.send_due(now)
            if self.camera.finished and self._dive_over_at is None:
                self._dive_over_at = now
                self._statustext("simulated dive finished")
                log.info("dive finished: %d frames sent", self.camera.stats.frames_sent)
            if self._dive_over_at is not None and now - self._dive_over_at >= self.cfg.linger_s:
                break
            time.sleep(POLL_S)
        self.stats.camera_frames_sent = self.camera.stats.frames_sent
        self.stats.camera_frames_late = self.camera.stats.frames_late
        return self.stats

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
        for lk in self.links:
            try:
                lk.conn.close()
            except OSError:
                pass

    # ------------------------------------------------------------------ clock and state

    def frame_index(self, now: float) -> int:
        if self.camera_t0 is None:
            return 0
        return max(0, min(self.n_frames - 1, int(math.floor((now - self.camera_t0) * self.fps + 1e-9))))

    def clock(self, now: float, frame: int) -> telemetry.Clock:
        boot_ms = int((now - self.boot) * 1000)
        if self.camera_t0 is None or (self.camera is not None and self.camera.finished):
            sample_ms = boot_ms
        else:
            sample_ms = int(round((self.camera_offset_s + frame / self.fps) * 1000))
        return telemetry.Clock(boot_ms, int(time.time() * 1e6), sample_ms)

    # ------------------------------------------------------------------ routing and commands

    def poll(self, now: float) -> None:
        assert self.router is not None
        for lk in self.links:
            for msg in drain(lk.conn):
                lk.rx += 1
                lk.last_rx_s = now
                name = msg.get_type()
                self.stats.messages_in[name] = self.stats.messages_in.get(name, 0) + 1
                self.router.learn(lk, msg)
                if self._inject_drop(msg):
                    continue
                d: Decision = self.router.decide(lk, msg)
                buf = msg.get_msgbuf()
                for out in d.forward_to:
                    out.write(bytes(buf))
                    self.stats.forwarded += 1
                if d.local:
                    self.handle(lk, msg, now)

    def _inject_drop(self, msg: Any) -> bool:
        if msg.get_type() != "CAMERA_IMAGE_CAPTURED":
            return False
        idx = int(msg.image_index)
        if idx in self.cfg.drop_image_indices and idx not in self._dropped_once:
            self._dropped_once.add(idx)
            self.stats.dropped_image_indices.append(idx)
            log.info("fault injection: dropped CAMERA_IMAGE_CAPTURED image_index %d", idx)
            return True
        return False

    def handle(self, lk: Link, msg: Any, now: float) -> None:
        name = msg.get_type()
        if name not in ("COMMAND_LONG", "COMMAND_INT"):
            return
        cmd = int(msg.command)
        self.stats.commands[cmd] = self.stats.commands.get(cmd, 0) + 1
        p1, p2 = float(msg.param1), float(msg.param2)
        result = mavlink.MAV_RESULT_UNSUPPORTED
        send_after: int | None = None
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p1)
            if mid in telemetry.ENCODERS:
                self.schedules[lk.name].set(mid, p2)
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p1)
            iv = self.schedules[lk.name].interval.get(mid)
            us = -1 if iv is None else int(round(iv * 1e6))
            lk.conn.mav.send(lk.conn.mav.message_interval_encode(mid, 0 if mid not in telemetry.ENCODERS else us))
            result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p1)
            if mid in telemetry.ENCODERS:
                send_after = mid
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        ack = lk.conn.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        lk.conn.mav.send(ack)
        if send_after is not None:
            self._send_one(lk, send_after, now)

    # ------------------------------------------------------------------ telemetry

    def _send_one(self, lk: Link, msg_id: int, now: float) -> None:
        frame = self.frame_index(now)
        pose = self.world.pose(frame)
        encoder = telemetry.ENCODERS[msg_id][0]
        clock = self.clock(now, frame)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            msg = telemetry.global_position_int(lk.conn.mav, pose, clock, self.cfg.origin)
        else:
            msg = encoder(lk.conn.mav, pose, clock)
        lk.conn.mav.send(msg)
        lk.tx += 1

    def send_due(self, now: float) -> None:
        for lk in self.links:
            for mid in self.schedules[lk.name].due(now):
                self._send_one(lk, mid, now)

    def _statustext(self, text: str) -> None:
        for lk in self.links:
            lk.conn.mav.send(lk.conn.mav.statustext_encode(mavlink.MAV_SEVERITY_INFO, text.encode()[:50]))


def run(cfg: VehicleConfig, stop: threading.Event, world: Any | None = None) -> VehicleStats:
    """Start a vehicle, run it until ``stop`` or the end of the dive, always close it."""
    v = Vehicle(cfg, world)
    try:
        v.start()
        return v.run(stop)
    finally:
        v.close()
