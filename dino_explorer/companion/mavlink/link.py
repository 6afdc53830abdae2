"""The MAVLink link (pymavlink ``mavutil``): one I/O thread, a TX lock, vehicle link health.

Connection strings: a serial device (``/dev/ttyACM0``, with ``baud``), ``udpin:HOST:PORT``,
``udpout:HOST:PORT``, ``tcp:HOST:PORT``. Always MAVLink 2. The I/O thread receives, dispatches
each message to the callbacks registered with :meth:`MavLink.on` and sends our HEARTBEAT at
``heartbeat_hz``; a serial device that is absent or unplugged is reopened every few seconds.
The vehicle is the first heartbeat from an autopilot (autopilot != MAV_AUTOPILOT_INVALID, type
not GCS / onboard controller); the link is up while its heartbeats keep coming. With
``system_id = 0`` we take the vehicle's system id.

No input ends or stalls the thread. Each received message goes through, in order: frame checks
(junk, bad CRC, truncated, unsigned / wrongly signed with signing on: pymavlink's ``BAD_DATA``),
source control (:mod:`dino_explorer.companion.mavlink.guard`), field checks and time order
(:mod:`dino_explorer.companion.mavlink.validate`), then the callbacks. A message failing a step is dropped and
counted in :attr:`MavLink.drops` (``reason.TYPE``; :meth:`MavLink.drop_summary` for the status
line); a callback that raises is logged once per message type with its traceback, then only
counted (``error.TYPE``). ``udpin`` sends to a bounded, expiring peer set
(:mod:`dino_explorer.companion.mavlink.peers`); ``signing_key_file`` turns on MAVLink 2 signing
(:mod:`dino_explorer.companion.mavlink.signing`). Other exceptions in the thread (bugs, not input) are
re-raised in the caller by :meth:`MavLink.check`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)
from dino_explorer.companion.config import MavlinkConfig
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.mavlink import messages, signing, validate
from dino_explorer.companion.mavlink.guard import (
    DropCounts,
    RejectReport,
    Sources,
    frame_reason,
    is_autopilot_heartbeat,
)
from dino_explorer.companion.mavlink.peers import PeerSet, PeerUdpIn, open_udpin

log = logging.getLogger(__name__)

NET_SCHEMES = ("udpin", "udpout", "tcp")
REOPEN_S = 3.0
REJECT_REPORT_S = 60.0  # at most one log line of rejected frames per this many seconds

Callback = Callable[[Any, float], object]  # (message, receive time); the result is ignored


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


def _tcp_disconnected() -> None:
    raise ConnectionResetError("TCP peer closed the connection")


class MavLink:
    def __init__(self, cfg: MavlinkConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.conn_str = check_connection(cfg.connection)
        self.clock = clock
        self.system_id = cfg.system_id or 1
        self.component_id = cfg.component_id
        self.sources = Sources(cfg.allowed_sysids, cfg.system_id)
        self.drops = DropCounts()
        self._rejects = RejectReport(REJECT_REPORT_S)
        self._order = validate.TimeOrder()
        self._logged: set[str] = set()  # message types whose callback failure was logged
        self._key = signing.load_key(cfg.signing_key_file) if cfg.signing_key_file else None
        self.peers = PeerSet(cfg.udp_max_peers, cfg.udp_peer_timeout_s, clock)
        self._last_vehicle_hb = -float("inf")
        self._was_up = False
        self._conn: Any = None
        self._tx = threading.Lock()
        self._as: dict[int, Any] = {}  # component id -> its MAVLink encoder on this connection
        self._callbacks: dict[str, list[Callback]] = defaultdict(list)
        self._up_hooks: list[Callable[[], object]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.sent = 0
        self.received = 0

    # ------------------------------------------------------------------ api
    @property
    def vehicle_sysid(self) -> int | None:
        return self.sources.vehicle[0] if self.sources.vehicle else None

    @property
    def vehicle_compid(self) -> int | None:
        return self.sources.vehicle[1] if self.sources.vehicle else None

    @property
    def signing(self) -> bool:
        return self._key is not None

    def drop_summary(self) -> str:
        """Dropped input for the status line: ``0`` or ``57(junk:40,foreign.HEARTBEAT:12,...)``."""
        return self.drops.summary()

    def on(self, msg_type: str, cb: Callback) -> None:
        """Call ``cb(msg, t_s)`` in the I/O thread for every received ``msg_type``."""
        self._callbacks[msg_type].append(cb)

    def on_vehicle_up(self, hook: Callable[[], object]) -> None:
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
    def _open(self, first: bool = True) -> None:
        kwargs: dict[str, Any] = dict(
            source_system=self.system_id,
            source_component=self.component_id,
            dialect=self.cfg.dialect,
            autoreconnect=True,
        )
        if self.conn_str.startswith("/") or self.conn_str.upper().startswith("COM"):
            kwargs["baud"] = self.cfg.baud
        if not first and self.conn_str.startswith("tcp:"):
            kwargs["retries"] = 0  # one attempt: the I/O thread tries again every REOPEN_S
        try:
            if self.conn_str.startswith("udpin:"):
                conn = open_udpin(
                    self.conn_str[len("udpin:") :], self.peers, self.system_id, self.component_id, self.cfg.dialect
                )
            else:
                conn = mavutil.mavlink_connection(self.conn_str, **kwargs)
        except OSError as exc:
            if first and self.conn_str.startswith(NET_SCHEMES):
                raise UserError(f"[mavlink].connection = {self.conn_str!r}: cannot open ({exc})") from None
            log.warning("MAVLink %s cannot be opened (%s); retrying every %.0f s", self.conn_str, exc, REOPEN_S)
            return
        if self._key is not None:
            signing.enable(conn, self._key)
        if self.conn_str.startswith("tcp:"):
            # pymavlink reconnects a TCP link by itself inside recv() and send(), from whichever
            # thread hits the EOF: two threads then race on its socket (AttributeError) and a
            # sender blocks for seconds of connect retries. Hand the disconnect to the I/O thread.
            conn.handle_eof = conn.handle_disconnect = _tcp_disconnected
        if not first:
            # a new connection may reach a restarted autopilot that forgot our stream requests:
            # its next HEARTBEAT counts as the vehicle coming up (the up hooks ask again), and its
            # boot clock starts again: a step back of less than RESTART_MS is no replay then
            self._last_vehicle_hb = -float("inf")
            self._order = validate.TimeOrder()
        with self._tx:
            self._conn = conn
        log.info(
            "MAVLink %s open as %d/%d (MAVLink 2, %s)",
            self.conn_str,
            self.system_id,
            self.component_id,
            "signed" if self._key is not None else "unsigned",
        )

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
                        self._open(first=False)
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
                        conn, self._conn = self._conn, None
                    try:
                        conn.close()
                    except (OSError, AttributeError):
                        pass
                    continue
                except Exception:
                    self._failed("parse", "junk")
                    if isinstance(self._conn, PeerUdpIn):
                        self._conn.reset_parser()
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
            reason = frame_reason(msg)
            if reason == "badsig" and getattr(self._conn.mav, "signing_failure", "") == "clock":
                reason = "oldstamp"  # the key is right, its clock lags: let it hear us (signing.py)
                if isinstance(self._conn, PeerUdpIn) and self._conn.source_addr is not None:
                    self.peers.heard(self._conn.source_addr)
            self.drops.add(reason)
            report = self._rejects.add(reason, self.clock())
            if report is not None:
                log.warning(
                    "MAVLink: rejected %s; counted in the status line's mav_drop, at most one line per %.0f s",
                    report,
                    REJECT_REPORT_S,
                )
            return
        self.received += 1
        if mtype == "PARAM_VALUE" and self._conn is not None:
            # pymavlink keeps every parameter name of every sender forever; we read none
            self._conn.param_state.clear()
        t = self.clock()
        came_up = False
        if mtype == "HEARTBEAT":
            verdict = self._on_heartbeat(msg, t)
            if verdict is None:
                return
            came_up = verdict
        handlers = self._callbacks.get(mtype)
        if not self.sources.accepts(msg):
            if handlers:
                self.drops.add("foreign", mtype)
            return
        problem = validate.check(msg, (self.system_id, self.component_id))
        if problem is not None:
            if self.drops.add("bad", mtype) == 1:
                log.warning(
                    "dropped a bad %s from %d/%d: %s (further ones are counted: bad.%s)",
                    mtype,
                    msg.get_srcSystem(),
                    msg.get_srcComponent(),
                    problem,
                    mtype,
                )
            return
        if isinstance(self._conn, PeerUdpIn) and self._conn.source_addr is not None:
            self.peers.heard(self._conn.source_addr, vehicle=self.sources.from_vehicle(msg))
        if came_up:  # after the peer is known: the stream requests must reach it
            for hook in self._up_hooks:
                try:
                    hook()
                except Exception:
                    self._failed("vehicle-up hook")
        if not handlers:
            return
        if mtype != "HEARTBEAT" and self.sources.from_vehicle(msg):
            t_ms = validate.boot_ms(msg)
            if t_ms is not None and self._order.check(mtype, t_ms) is not None:
                self.drops.add("stale", mtype)
                return
        for cb in handlers:
            try:
                cb(msg, t)
            except Exception:
                self._failed(mtype)

    def _failed(self, kind: str, reason: str = "error") -> None:
        """Count an exception raised while handling input; its traceback is logged the first
        time for each kind only (an attacker repeating it must not flood the journal)."""
        self.drops.add(reason, kind if reason == "error" else None)
        if kind not in self._logged:
            self._logged.add(kind)
            log.exception(
                "handling MAVLink %s failed; the message is dropped (further failures "
                "are counted only: %s in the status line)",
                kind,
                f"error.{kind}" if reason == "error" else reason,
            )

    def _on_heartbeat(self, msg: Any, t: float) -> bool | None:
        """Bookkeeping of a HEARTBEAT: None when it is dropped (counted), else whether the
        vehicle link just came up."""
        reason = validate.heartbeat(msg)
        if reason is not None:
            self.drops.add("bad", "HEARTBEAT")
            return None
        if not is_autopilot_heartbeat(msg):
            return False  # a GCS, another onboard component: callbacks may want it
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        verdict = self.sources.lock(msg)
        if verdict == "foreign":
            if self.drops.add("foreign", "HEARTBEAT") == 1:
                log.warning(
                    "ignoring autopilot %d/%d: the link is locked onto %s",
                    sysid,
                    compid,
                    self.sources.vehicle or f"system {self.cfg.system_id}",
                )
            return None
        if verdict == "locked":
            log.info("vehicle found: system %d component %d (type %d)", sysid, compid, msg.type)
        if self.cfg.system_id == 0 and self.system_id != sysid:
            self.system_id = sysid
            with self._tx:
                if self._conn is not None:
                    self._conn.mav.srcSystem = sysid
        came_up = not self.link_up
        self._last_vehicle_hb = t
        if came_up:
            self._was_up = True
            # back after a heartbeat gap (an autopilot restart takes longer than link_timeout_s):
            # its boot clock may have started again
            self._order = validate.TimeOrder()
        return came_up
