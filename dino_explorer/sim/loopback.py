"""Vehicle + companion daemon + ground station wired together on loopback, in threads.

Used by ``dino-explorer demo`` and by the end-to-end test. :func:`run_loopback` renders the
dive to ``out/dive`` first (so the camera keeps real time and the replay can read the same
MP4), then starts the ground station, the vehicle and the daemon, starts the camera once the
daemon listens on the camera port, runs the dive, ends the daemon's camera stream (the daemon
then finishes its analysis, writes the pending clips and stops), lets the ground station fetch
what is missing, and joins everything (bounded).
"""

from __future__ import annotations

import logging
import shutil
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dino_explorer.companion.config import Config, config_from_dict
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.uplink.rtp import sdp_text
from dino_explorer.ground.station import GroundConfig, GroundResult, GroundStation
from dino_explorer.sim.vehicle import Vehicle, VehicleConfig, VehicleStats

log = logging.getLogger(__name__)

JOIN_S = 20.0
CATCH_UP_S = 30.0
HOST = "127.0.0.1"


def udp_port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((HOST, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def udp_port_bound(port: int) -> bool:
    """Whether some socket is bound to UDP ``port``: read passively from /proc/net/udp on Linux
    (a test bind could collide with the daemon's own bind), by a test bind elsewhere."""
    try:
        text = Path("/proc/net/udp").read_text(encoding="ascii")
    except OSError:
        return not udp_port_free(port)
    want = f":{port:04X}"
    return any(line.split()[1].endswith(want) for line in text.splitlines()[1:] if len(line.split()) > 1)


def free_udp_ports(n: int, start: int = 40000, pairs: bool = False) -> list[int]:
    """``n`` free loopback UDP ports (even ports with a free successor when ``pairs``: RTP+RTCP)."""
    out: list[int] = []
    p = start + (start % 2 if pairs else 0)
    while len(out) < n and p < 65000:
        if udp_port_free(p) and (not pairs or udp_port_free(p + 1)):
            out.append(p)
            p += 2 if pairs else 1
        p += 2 if pairs else 1
    if len(out) < n:
        raise UserError(f"cannot find {n} free UDP ports on {HOST}")
    return out


@dataclass(frozen=True)
class LoopbackConfig:
    out_dir: Path
    seed: int = 0
    minutes: float = 1.5
    scenario: Path | None = None
    width: int = 640
    height: int = 360
    fps: float = 30.0
    daemon: dict[str, Any] = field(default_factory=dict)  # config overrides, by section
    extra_gcs: tuple[tuple[str, int], ...] = ()
    drop_image_indices: tuple[int, ...] = ()
    port_base: int = 40000
    # write what the daemon captured to out/captured.mov (lossless), with the daemon's frame
    # times starting at 0 and no analysis frame skipped, so a replay of it is the same run
    record_capture: bool = False
    settle_s: float = 20.0
    progress: bool = True
    # the real ArduSub SITL binary (dino_explorer.sim.ardusub): it routes the MAVLink, the daemon on its SERIAL1
    # and the ground station on its SERIAL0; the simulated vehicle then only streams the camera
    autopilot: Path | None = None


@dataclass(frozen=True)
class LoopbackResult:
    out_dir: Path
    dive: dict[str, Path]
    annotations: dict[str, Any]
    duration_s: float
    ground: GroundResult
    vehicle: VehicleStats
    daemon_config: Config
    dive_offset_s: float  # daemon clock time of camera frame 0
    daemon_ledger: Any
    captured: Path | None  # the recording of what the daemon captured, when asked for


def daemon_config(cfg: LoopbackConfig, cam_sdp: Path, mav_conn: str, up_port: int, up_sdp: Path) -> Config:
    base: dict[str, dict[str, Any]] = {k: dict(v) for k, v in cfg.daemon.items()}
    overrides: dict[str, dict[str, Any]] = {
        "camera": {"source": str(cam_sdp)},
        "mavlink": {"connection": mav_conn},
        "uplink": {"host": HOST, "port": up_port, "sdp_path": str(up_sdp)},
        "clips": {"http_bind": HOST, "http_port": 0, "url_host": HOST},
        "state": {"dir": str(cfg.out_dir / "state")},
    }
    for sec, vals in overrides.items():
        base.setdefault(sec, {}).update(vals)
    return config_from_dict(base, "<loopback demo>", env={})


def run_loopback(
    cfg: LoopbackConfig, stop: threading.Event | None = None, on_refresh: Callable[[GroundStation], None] | None = None
) -> LoopbackResult:
    from dino_explorer.companion.daemon import Daemon
    from dino_explorer.sim.world import World, load_scenario

    stop = stop or threading.Event()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("state", "clips", "ardusub"):  # our own outputs of a previous run (the event log continues otherwise)
        shutil.rmtree(out / stale, ignore_errors=True)
    (out / "ground.jsonl").unlink(missing_ok=True)
    world = World(
        seed=cfg.seed,
        minutes=cfg.minutes,
        scenario=load_scenario(cfg.scenario),
        width=cfg.width,
        height=cfg.height,
        fps=cfg.fps,
    )
    log.info("rendering the %.0f s synthetic dive (seed %d) to %s", world.duration_s, cfg.seed, out / "dive")
    dive = world.write(out / "dive", progress=cfg.progress and sys.stderr.isatty())
    gcs_port, comp_port = free_udp_ports(2, cfg.port_base)
    cam_port, up_port = free_udp_ports(2, cfg.port_base + 100, pairs=True)
    cam_sdp, up_sdp = out / "camera.sdp", out / "uplink.sdp"
    up_sdp.write_text(sdp_text(HOST, up_port), encoding="ascii")
    sitl = None
    gcs_url, comp_conn = f"udpin:{HOST}:{gcs_port}", f"udpin:{HOST}:{comp_port}"
    if cfg.autopilot is not None:
        from dino_explorer.sim.ardusub import ArduSub

        if cfg.drop_image_indices:
            raise UserError("--drop-image-index drops in the simulated vehicle's router; the real autopilot has none")
        if cfg.extra_gcs:
            raise UserError(
                "--extra-gcs forwards from the simulated vehicle's router; with the real autopilot "
                "connect QGroundControl / MAVProxy to its SERIAL2 (printed at start) instead"
            )
        sitl = ArduSub(cfg.autopilot, out / "ardusub")
        gcs_url, comp_conn = f"tcp:{HOST}:{sitl.gcs_port}", f"tcp:{HOST}:{sitl.companion_port}"
    dcfg = daemon_config(cfg, cam_sdp, comp_conn, up_port, up_sdp)

    ground = GroundStation(
        GroundConfig(
            mavlink_url=gcs_url,
            sdp_path=up_sdp,
            jsonl_path=out / "ground.jsonl",
            clips_dir=out / "clips",
            camera_fps=cfg.fps,
            view=on_refresh is not None,
        ),
        on_refresh,
    )
    vehicle = Vehicle(
        VehicleConfig(
            gcs_url=f"udpout:{HOST}:{gcs_port}",
            companion_url=f"udpout:{HOST}:{comp_port}",
            extra_gcs=cfg.extra_gcs,
            seed=cfg.seed,
            minutes=cfg.minutes,
            scenario=cfg.scenario,
            video=dive["video"],
            width=cfg.width,
            height=cfg.height,
            fps=cfg.fps,
            video_port=cam_port,
            sdp_path=cam_sdp,
            auto_camera=False,
            linger_s=24 * 3600.0,
            drop_image_indices=cfg.drop_image_indices,
            mavlink=sitl is None,
        ),
        world,
    )
    from dino_explorer.companion.camera import Camera
    from dino_explorer.companion.services import Clock
    from dino_explorer.sim.capture_tap import CaptureTap

    captured = out / "captured.mov" if cfg.record_capture else None
    if captured is not None:
        captured.unlink(missing_ok=True)
    stops = {k: threading.Event() for k in ("ground", "vehicle", "daemon")}
    errors: list[tuple[str, BaseException]] = []
    results: dict[str, Any] = {}

    def guard(name: str, fn: Callable[[], Any]) -> Callable[[], None]:
        def body() -> None:
            try:
                results[name] = fn()
            except BaseException as exc:  # re-raised below, in the caller's thread
                log.exception("%s failed", name)
                errors.append((name, exc))
                stop.set()

        return body

    threads: dict[str, threading.Thread] = {}
    try:
        if sitl is not None:
            sitl.start()
            log.info(
                "ArduSub SITL: ground station on SERIAL0 (tcp:%d), daemon on SERIAL1 (tcp:%d); "
                "MAVProxy / QGroundControl can join on SERIAL2: tcp:%s:%d",
                sitl.gcs_port,
                sitl.companion_port,
                HOST,
                sitl.serial2_port,
            )
        ground.start()  # SERIAL0's first client: the autopilot's main loop starts now
        if sitl is not None:
            sitl.wait_listening(sitl.companion_port)
        vehicle.start()  # writes the camera SDP the daemon's camera opens
        # rebase only when recording: a replay of the recording then starts its analysis slots
        # where the daemon did (the daemon's telemetry cue needs its own clock otherwise)
        clock = Clock()  # the daemon's: its camera stamps frames with it
        tap = CaptureTap(
            Camera(dcfg.camera, clock), captured, rebase=captured is not None, no_skip=captured is not None
        )
        daemon = Daemon(dcfg, frame_source=tap, clock=clock)
        threads["ground"] = threading.Thread(
            target=guard("ground", lambda: ground.run(stops["ground"])), name="demo-ground"
        )
        threads["vehicle"] = threading.Thread(
            target=guard("vehicle", lambda: vehicle.run(stops["vehicle"])), name="demo-vehicle"
        )
        threads["daemon"] = threading.Thread(
            target=guard("daemon", lambda: daemon.run(stops["daemon"])), name="demo-daemon"
        )
        for t in threads.values():
            t.start()
        deadline = time.monotonic() + 90.0
        while not udp_port_bound(cam_port) and not stop.is_set() and not errors:
            if time.monotonic() > deadline:
                raise UserError("the daemon did not open the simulated camera within 90 s")
            time.sleep(0.05)
        time.sleep(0.3)
        vehicle.start_camera()
        camera = vehicle.camera
        assert camera is not None  # start_camera() asserts it too
        cam_daemon_t = daemon.clock() - (time.monotonic() - (vehicle.camera_t0 or time.monotonic()))
        # the vehicle keeps routing until we stop it; the dive is over when its camera is
        while not camera.finished and threads["vehicle"].is_alive() and not stop.is_set():
            time.sleep(0.1)
        # end of the dive = end of the camera stream: the daemon finishes its analysis and stops
        time.sleep(0.5)  # frames in flight
        tap.end_of_stream()
        deadline = time.monotonic() + CATCH_UP_S
        while threads["daemon"].is_alive() and not stop.is_set() and time.monotonic() < deadline:
            threads["daemon"].join(0.2)
        time.sleep(0.5)  # its last messages through the router
    finally:
        stops["daemon"].set()
        if "daemon" in threads:
            threads["daemon"].join(JOIN_S)
        if not stop.is_set() and not errors:
            ground.settle(cfg.settle_s)
        for name in ("vehicle", "ground"):
            stops[name].set()
            if name in threads:
                threads[name].join(JOIN_S)
        vehicle.close()
        result = ground.result()
        ground.close()
        if sitl is not None:
            sitl.stop()
        alive = [n for n, t in threads.items() if t.is_alive()]
        if alive:
            log.error("threads still running after shutdown: %s", ", ".join(alive))
    if errors:
        raise errors[0][1]
    ledger = daemon.services.video.ledger()
    # frame times the daemon used = its clock - tap.offset; the dive's clock starts at frame 0
    dive_offset = cam_daemon_t - tap.offset
    if tap.first_index:
        log.warning("the daemon's first frame was camera frame %d, not 0", tap.first_index)
    return LoopbackResult(
        out,
        dive,
        world.annotations(),
        world.duration_s,
        result,
        vehicle.stats,
        dcfg,
        dive_offset,
        ledger,
        captured if captured and captured.exists() else None,
    )
