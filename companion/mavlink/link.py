"""The MAVLink link (pymavlink ``mavutil``): one I/O thread, a TX lock, vehicle link health.

Connection strings: a serial device (``/dev/ttyACM0``, with ``baud``), ``udpin:HOST:PORT``,
``udpout:HOST:PORT``, ``tcp:HOST:PORT``. Always MAVLink 2. The I/O thread receives, dispatches
each message to the callbacks registered with :meth:`MavLink.on` and sends our HEARTBEAT at
``heartbeat_hz``; a serial device that is absent or unplugged is reopened every few seconds.
The vehicle is the first heartbeat from an autopilot (autopilot != MAV_AUTOPILOT_INVALID, type
not GCS / onboard controller); the link is up while its heartbeats keep coming. With
``system_id = 0`` we take the vehicle's system id. Exceptions in the thread are re-raised in
the caller by :meth:`MavLink.check`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict
from typing import Any, Callable

import companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from companion.config import MavlinkConfig
from companion.errors import UserError
from companion.mavlink import messages

log = logging.getLogger(__name__)

NET_SCHEMES = ("udpin", "udpout", "tcp")
REOPEN_S = 3.0
NOT_VEHICLE_TYPES = (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_CAMERA)

Callback = Callable[[Any, float], None]


def check_connection(conn: str) -> str:
    """Validate a connection string; returns it. Serial devices are paths (``/dev/...``)."""
    if conn.startswith("/") or conn.upper().startswith("COM"):
        return conn
    parts = conn.split(":")
    if len(parts) != 3 or parts[0] not in NET_SCHEMES or not parts[1]:
        raise UserError(
            f"[mavlink].connection = {conn!r} is not valid; use a serial device (/dev/ttyACM0) or "
            f"SCHEME:HOST:PORT with SCHEME one of {', '.join(NET_SCHEMES)}"
        )
    try:
        port = int(parts[2])
    except ValueError:
        raise UserError(f"[mavlink].connection = {conn!r}: port {parts[2]!r} is not an integer") from None
    if not 1 <= port <= 65535:
        raise UserError(f"[mavlink].connection = {conn!r}: port {port} is out of range [1, 65535]")
    return conn


class MavLink:
    def __init__(self, cfg: MavlinkConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.conn_str = check_connection(cfg.connection)
        self.clock = clock
        self.system_id = cfg.system_id or 1
        self.component_id = cfg.component_id
        self.vehicle_sysid: int | None = None
        self.vehicle_compid: int | None = None
        self._last_vehicle_hb = -float("inf")
        self._was_up = False
        self._conn: Any = None
        self._tx = threading.Lock()
        self._as: dict[int, Any] = {}  # component id -> its MAVLink encoder on this connection
        self._callbacks: dict[str, list[Callback]] = defaultdict(list)
        self._up_hooks: list[Callable[[], None]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.sent = 0
        self.received = 0

    # ------------------------------------------------------------------ api
    def on(self, msg_type: str, cb: Callback) -> None:
        """Call ``cb(msg, t_s)`` in the I/O thread for every received ``msg_type``."""
        self._callbacks[msg_type].append(cb)

    def on_vehicle_up(self, hook: Callable[[], None]) -> None:
        """Call ``hook()`` each time the vehicle link comes up (first heartbeat, or after a loss)."""
        self._up_hooks.append(hook)

    @property
    def link_up(self) -> bool:
        return self.clock() - self._last_vehicle_hb <= self.cfg.link_timeout_s

    @property
    def state(self) -> str:
        if self._conn is None:
            return "closed"
        return "up" if self.link_up else ("lost" if self.vehicle_sysid is not None else "no-vehicle")

    def start(self) -> None:
        self._open()
        self._thread = threading.Thread(target=self._run, name="mavlink-io", daemon=True)
        self._thread.start()

    def wait_vehicle(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        end = self.clock() + timeout_s
        while self.clock() < end:
            self.check()
            if self.link_up or (stop is not None and stop.is_set()):
                break
            time.sleep(0.05)
        return self.link_up

    def send(self, msg: Any) -> bool:
        """Send one message object; False when no connection is open (message dropped)."""
        with self._tx:
            conn = self._conn
            if conn is None:
                return False
            try:
                conn.mav.send(msg)
            except OSError as exc:
                log.debug("mavlink send failed: %s", exc)
                return False
            self.sent += 1
            return True

    def send_as(self, msg: Any, component_id: int) -> bool:
        """Send as another component of our system (the camera component): own sequence
        numbers, our current system id and the link's signing state (shared, so signed
        timestamps stay monotonic across components). False when no connection is open."""
        with self._tx:
            conn = self._conn
            if conn is None:
                return False
            enc = self._as.get(component_id)
            if enc is None or enc.file is not conn:  # first use, or the link was reopened
                enc = type(conn.mav)(conn, srcSystem=conn.mav.srcSystem, srcComponent=component_id)
                self._as[component_id] = enc
            enc.srcSystem, enc.signing = conn.mav.srcSystem, conn.mav.signing
            try:
                enc.send(msg)
            except OSError as exc:
                log.debug("mavlink send as component %d failed: %s", component_id, exc)
                return False
            self.sent += 1
            return True

    def check(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        with self._tx:
            if self._conn is not None:
                try:
                    self._conn.close()
                except OSError:
                    pass
                self._conn = None

    # ------------------------------------------------------------------ internals
    def _open(self) -> None:
        kwargs: dict[str, Any] = dict(
            source_system=self.system_id, source_component=self.component_id,
            dialect=self.cfg.dialect, autoreconnect=True,
        )
        if self.conn_str.startswith("/") or self.conn_str.upper().startswith("COM"):
            kwargs["baud"] = self.cfg.baud
        try:
            conn = mavutil.mavlink_connection(self.conn_str, **kwargs)
        except OSError as exc:
            if self.conn_str.startswith(NET_SCHEMES):
                raise UserError(f"[mavlink].connection = {self.conn_str!r}: cannot open ({exc})") from None
            log.warning("MAVLink %s cannot be opened (%s); retrying every %.0f s",
                        self.conn_str, exc, REOPEN_S)
            return
        with self._tx:
            self._conn = conn
        log.info("MAVLink %s open as %d/%d (MAVLink 2)", self.conn_str, self.system_id, self.component_id)

    def _run(self) -> None:
        try:
            period = 1.0 / self.cfg.heartbeat_hz
            next_hb = self.clock()
            next_open = self.clock() + REOPEN_S
            while not self._stop.is_set():
                now = self.clock()
                if self._conn is None:
                    if now >= next_open:
                        next_open = now + REOPEN_S
                        self._open()
                    self._stop.wait(0.1)
                    continue
                if now >= next_hb:
                    next_hb = now + period
                    self.send(messages.heartbeat())
                self._check_lost()
                try:
                    msg = self._conn.recv_match(blocking=True, timeout=min(0.1, period))
                except OSError as exc:
                    log.warning("MAVLink receive failed (%s); reopening", exc)
                    with self._tx:
                        self._conn = None
                    continue
                if msg is not None:
                    self._dispatch(msg)
        except BaseException as exc:  # handed to the main thread by check()
            self._error = exc

    def _check_lost(self) -> None:
        up = self.link_up
        if self._was_up and not up:
            log.warning("vehicle heartbeat lost (no HEARTBEAT for %.1f s)", self.cfg.link_timeout_s)
        self._was_up = up

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        self.received += 1
        t = self.clock()
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg, t)
        for cb in self._callbacks.get(mtype, ()):
            cb(msg, t)

    def _on_heartbeat(self, msg: Any, t: float) -> None:
        if msg.autopilot == mav.MAV_AUTOPILOT_INVALID or msg.type in NOT_VEHICLE_TYPES:
            return
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if self.vehicle_sysid is None:
            log.info("vehicle found: system %d component %d (type %d)", sysid, compid, msg.type)
        elif sysid != self.vehicle_sysid:
            return
        self.vehicle_sysid, self.vehicle_compid = sysid, compid
        if self.cfg.system_id == 0 and self.system_id != sysid:
            self.system_id = sysid
            with self._tx:
                if self._conn is not None:
                    self._conn.mav.srcSystem = sysid
        came_up = not self.link_up
        self._last_vehicle_hb = t
        if came_up:
            self._was_up = True
            for hook in self._up_hooks:
                hook()
