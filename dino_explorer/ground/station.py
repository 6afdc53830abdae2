"""Ground-station listener: MAVLink from the vehicle (and its companion), the video uplink, clips.

Nothing in it is specific to the simulator. It listens on a MAVLink link as a GCS (own
HEARTBEAT at 1 Hz, system 255), writes every message received to JSONL, keeps the companion's
surprise / threshold / BSR values (``NAMED_VALUE_FLOAT`` ``SURPRISE``, ``SURP_THR``, ``BSR``) and
its triggers (``CAMERA_IMAGE_CAPTURED``), detects gaps in ``image_index`` (and in the
``image_count`` of ``CAMERA_CAPTURE_STATUS``, asked for every few seconds) and asks for the
missing ones with ``MAV_CMD_REQUEST_MESSAGE`` (param1 = 263, param2 = index), bounded; downloads
each clip from ``file_url``; and counts the frames of the RTP uplink (from its SDP) and of the
clips to measure BSR (:mod:`dino_explorer.sim.video_counter`).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dino_explorer.companion.errors import UserError
from dino_explorer.ground.clip_fetch import ClipFetcher
from dino_explorer.ground.gaps import IndexTracker
from dino_explorer.sim.mav import check_url, connect, drain, mavlink
from dino_explorer.sim.video_counter import CLOCK_HZ, FrameCount, RtpFrameCounter, count_frames, decode_pts

log = logging.getLogger(__name__)

GCS_SYSID, GCS_COMPID = 255, 190  # MAV_COMP_ID_MISSIONPLANNER
STATUS_REQUEST_S = 3.0
LINK_TIMEOUT_S = 3.0
STREAM_END_GAP_S = 1.0  # analysis samples come at ~10 Hz: a longer gap before the last is a flush


def analysis_span(times: list[float], max_gap_s: float = STREAM_END_GAP_S) -> tuple[float, float] | None:
    """First and last analysis time of the companion's ``SURPRISE`` samples (sorted).

    A last sample more than ``max_gap_s`` after the one before it is dropped: when a stream
    stops, FFmpeg hands out the frame it still holds only at its read timeout (~2 s later), and
    the companion stamps it then.
    """
    if not times:
        return None
    end = len(times)
    while end > 1 and times[end - 1] - times[end - 2] > max_gap_s:
        end -= 1
    return times[0], times[end - 1]


@dataclass(frozen=True)
class GroundConfig:
    mavlink_url: str = "udpin:127.0.0.1:14550"
    sdp_path: Path | None = None
    jsonl_path: Path | None = None
    clips_dir: Path | None = None
    camera_fps: float = 30.0
    window_s: float | None = 3.0  # the companion's full-rate half-window (None: count whole clips)
    duration_s: float | None = None  # stop after this long (None: until stopped)
    first_index: int = 0
    max_tries: int = 5
    retry_s: float = 1.0
    view: bool = True
    view_interval_s: float = 1.0

    def __post_init__(self) -> None:
        check_url(self.mavlink_url, "--mavlink")
        if not 1.0 <= self.camera_fps <= 240.0:
            raise UserError(f"--camera-fps {self.camera_fps} is out of range [1, 240]")
        if self.sdp_path is not None and not Path(self.sdp_path).is_file():
            raise UserError(f"--sdp {self.sdp_path}: no such file")
        if self.duration_s is not None and self.duration_s <= 0:
            raise UserError(f"--duration {self.duration_s} must be > 0 s")


@dataclass
class Trigger:
    index: int
    t_s: float
    file_url: str
    via_request: bool
    received_wall: float


@dataclass
class GroundState:
    started: float = field(default_factory=time.monotonic)
    messages: int = 0
    by_type: dict[str, int] = field(default_factory=dict)
    vehicle_hb: float | None = None
    companion_hb: float | None = None
    companion: tuple[int, int] | None = None  # (sysid, compid) of the camera component
    surprise: float | None = None
    surprise_series: list[tuple[float, float]] = field(default_factory=list)
    threshold: float | None = None
    threshold_series: list[tuple[float, float]] = field(default_factory=list)
    daemon_bsr: float | None = None
    triggers: dict[int, Trigger] = field(default_factory=dict)
    statustexts: list[str] = field(default_factory=list)
    first_t: float | None = None  # companion clock (s) of the earliest frame it reported
    last_t: float | None = None

    def link_state(self, now: float) -> str:
        up = lambda t: t is not None and now - t < LINK_TIMEOUT_S  # noqa: E731
        vehicle, companion = ("up" if up(t) else "down" for t in (self.vehicle_hb, self.companion_hb))
        return f"vehicle {vehicle}, companion {companion}"


@dataclass(frozen=True)
class GroundResult:
    triggers: tuple[Trigger, ...]
    missing: tuple[int, ...]
    lost: tuple[int, ...]
    recovered: tuple[int, ...]
    requests_sent: int
    frames: FrameCount | None
    daemon_bsr: float | None
    clips: tuple[Path, ...]
    messages: int
    surprise_series: tuple[tuple[float, float], ...]
    threshold: float | None
    threshold_series: tuple[tuple[float, float], ...] = ()


class GroundStation:
    def __init__(self, cfg: GroundConfig, on_refresh: Callable[[GroundStation], None] | None = None) -> None:
        self.cfg = cfg
        self.state = GroundState()
        self.tracker = IndexTracker(cfg.first_index, cfg.max_tries, cfg.retry_s)
        self.conn: Any = None
        self.video: RtpFrameCounter | None = None
        self.clips: ClipFetcher | None = None
        self._jsonl: Any = None
        self._on_refresh = on_refresh
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        c = self.cfg
        if c.jsonl_path is not None:
            Path(c.jsonl_path).parent.mkdir(parents=True, exist_ok=True)
            try:
                self._jsonl = open(c.jsonl_path, "a", encoding="utf-8")
            except OSError as exc:
                raise UserError(f"--jsonl {c.jsonl_path}: cannot be opened ({exc.strerror})") from None
        if c.sdp_path is not None:
            self.video = RtpFrameCounter(Path(c.sdp_path))
            self.video.start()
        if c.clips_dir is not None:
            self.clips = ClipFetcher(Path(c.clips_dir), retry_s=1.0)
            self.clips.start()
        self.conn = connect(c.mavlink_url, GCS_SYSID, GCS_COMPID, "--mavlink")
        log.info("ground station listening on %s", c.mavlink_url)

    def run(self, stop: threading.Event) -> GroundResult:
        next_hb = next_status = next_view = 0.0
        while not stop.is_set():
            now = time.monotonic()
            if self.cfg.duration_s is not None and now - self.state.started >= self.cfg.duration_s:
                break
            self.poll(now)
            if now >= next_hb:
                next_hb = now + 1.0
                self.conn.mav.heartbeat_send(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                )
            if self.state.companion is not None and now >= next_status:
                next_status = now + STATUS_REQUEST_S
                self.request(mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, 0)
            self.recover(now)
            if self._on_refresh is not None and now >= next_view:
                next_view = now + self.cfg.view_interval_s
                self._on_refresh(self)
            time.sleep(0.005)
        return self.result()

    def settle(self, timeout_s: float) -> bool:
        """Keep listening until every index is in and every clip is fetched (or timeout)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            now = time.monotonic()
            self.poll(now)
            self.recover(now)
            done = self.tracker.complete and (self.clips is None or self.clips.idle())
            if done:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        if self.video is not None:
            self.video.stop()
        if self.clips is not None:
            self.clips.stop()
        if self.conn is not None:
            self.conn.close()
        if self._jsonl is not None:
            self._jsonl.close()

    # ------------------------------------------------------------------ MAVLink

    def request(self, msg_id: int, param2: float) -> None:
        tsys, tcomp = self.state.companion or (1, 0)
        self.conn.mav.command_long_send(
            tsys, tcomp, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, float(msg_id), float(param2), 0, 0, 0, 0, 0
        )

    def recover(self, now: float) -> None:
        for idx in self.tracker.due(now):
            log.info("image_index %d missing: requesting it (try %d)", idx, self.tracker.pending[idx].tries)
            self._log_event({"event": "request", "image_index": idx, "try": self.tracker.pending[idx].tries})
            self.request(mavlink.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, idx)

    def poll(self, now: float) -> None:
        for msg in drain(self.conn):
            self.handle(msg, now)

    def handle(self, msg: Any, now: float) -> None:
        st = self.state
        name = msg.get_type()
        st.messages += 1
        st.by_type[name] = st.by_type.get(name, 0) + 1
        self._log_msg(msg)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if name == "HEARTBEAT":
            if msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                st.vehicle_hb = now
            elif msg.type != mavlink.MAV_TYPE_GCS:
                st.companion_hb = now
                st.companion = st.companion or src
        elif name == "NAMED_VALUE_FLOAT":
            key = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode().rstrip("\x00")
            t = msg.time_boot_ms / 1000.0
            if key == "SURPRISE":
                st.surprise = msg.value
                st.surprise_series.append((t, float(msg.value)))
                st.first_t = t if st.first_t is None else min(st.first_t, t)
                st.last_t = t if st.last_t is None else max(st.last_t, t)
            elif key == "SURP_THR":
                st.threshold = None if math.isnan(msg.value) else msg.value
                if st.threshold is not None:
                    st.threshold_series.append((t, float(msg.value)))
            elif key == "BSR":
                st.daemon_bsr = msg.value
        elif name == "CAMERA_IMAGE_CAPTURED":
            st.companion = src
            idx = int(msg.image_index)
            new = self.tracker.observe(idx)
            if new:
                raw = msg.file_url if isinstance(msg.file_url, str) else msg.file_url.decode(errors="replace")
                url = raw.rstrip("\x00")
                via = idx in self.tracker.recovered
                st.triggers[idx] = Trigger(idx, msg.time_boot_ms / 1000.0, url, via, now)
                log.info("trigger #%d at t=%.2f s%s", idx, msg.time_boot_ms / 1000.0, " (recovered)" if via else "")
                if url and self.clips is not None:
                    self.clips.submit(idx, url)
        elif name == "CAMERA_CAPTURE_STATUS":
            st.companion = src
            self.tracker.observe_count(int(msg.image_count))
        elif name == "STATUSTEXT":
            text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            st.statustexts = [*st.statustexts, text][-8:]

    def _log_msg(self, msg: Any) -> None:
        if self._jsonl is None:
            return
        d = msg.to_dict()
        for k, v in list(d.items()):
            if isinstance(v, (bytes, bytearray)):
                d[k] = v.decode(errors="replace").rstrip("\x00")
            elif isinstance(v, float) and not math.isfinite(v):
                d[k] = None
            elif isinstance(v, list):
                d[k] = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
        d["_wall"] = time.time()
        d["_src"] = [msg.get_srcSystem(), msg.get_srcComponent()]
        self._jsonl.write(json.dumps(d) + "\n")

    def _log_event(self, event: dict[str, Any]) -> None:
        if self._jsonl is not None:
            self._jsonl.write(json.dumps({"mavpackettype": "GROUND", "_wall": time.time(), **event}) + "\n")

    # ------------------------------------------------------------------ results

    def frame_count(self) -> FrameCount | None:
        if self.video is None:
            return None
        live = self.video.snapshot()
        clips = []
        if self.clips is not None:
            for r in list(self.clips.results):
                if r.path is not None:
                    try:
                        clips.append(decode_pts(r.path))
                    except Exception as exc:  # a broken clip is reported, not fatal
                        log.warning("clip %s cannot be decoded (%s)", r.path, exc)
        st = self.state
        times = analysis_span(sorted(t for t, _ in st.surprise_series))
        span = None if times is None else (int(round(times[0] * CLOCK_HZ)), int(round(times[1] * CLOCK_HZ)))
        windows = None
        if self.cfg.window_s is not None:
            w = self.cfg.window_s
            windows = [
                (int(round((t.t_s - w) * CLOCK_HZ)), int(round((t.t_s + w) * CLOCK_HZ))) for t in st.triggers.values()
            ]
        return count_frames(
            live, clips, self.cfg.camera_fps, span, self.video.untimed, windows=windows, span_only=span is not None
        )

    def result(self) -> GroundResult:
        clips = tuple(r.path for r in (self.clips.results if self.clips else []) if r.path)
        return GroundResult(
            tuple(sorted(self.state.triggers.values(), key=lambda t: t.index)),
            tuple(self.tracker.missing()),
            tuple(sorted(self.tracker.lost)),
            tuple(sorted(self.tracker.recovered)),
            self.tracker.requests_sent,
            self.frame_count(),
            self.state.daemon_bsr,
            clips,
            self.state.messages,
            tuple(self.state.surprise_series),
            self.state.threshold,
            tuple(self.state.threshold_series),
        )


def run(
    cfg: GroundConfig, stop: threading.Event, on_refresh: Callable[[GroundStation], None] | None = None
) -> GroundResult:
    g = GroundStation(cfg, on_refresh)
    try:
        g.start()
        return g.run(stop)
    finally:
        g.close()
