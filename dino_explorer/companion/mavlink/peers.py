"""``udpin`` with a bounded, expiring peer set instead of pymavlink's "everyone who ever wrote".

pymavlink 2.4's ``mavudp`` in server mode adds the source address of every datagram it receives
to ``clients`` and sends everything to all of them; with its default ``timeout = 0`` none is
ever dropped (one junk datagram from each of 300 source ports made 300 receivers of the whole
output). :class:`PeerUdpIn` sends only to the addresses in a :class:`PeerSet`, and the link
admits an address there only after a message from it passed the checks (valid frame, signature
when signing is on, a source the daemon listens to: the vehicle or an allowed system id). At
most ``max_peers`` are kept (the least recently heard goes first) and a peer not heard for
``timeout_s`` is dropped.

It also parses one datagram at a time: every frame of a datagram is handed out before the next
datagram is read (pymavlink reads one datagram per message, so a burst of multi-frame datagrams
grows its buffer without bound and attributes frames to the wrong sender); a partial frame left
at the end of a datagram is reported as ``BAD_DATA`` ("truncated"), since a MAVLink frame never
spans UDP datagrams; at most ``MAX_FRAMES_PER_DATAGRAM`` frames are taken from one datagram.
"""

from __future__ import annotations

import errno
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)

log = logging.getLogger(__name__)

Address = tuple[str, int]
MAX_FRAMES_PER_DATAGRAM = 64
LOG_CHANGES = 20  # peer changes logged at INFO; later ones at DEBUG (a spoofer must not flood the journal)


class PeerSet:
    """Addresses to send to: bounded (``max_peers``), each expiring ``timeout_s`` after it was
    last heard. Bookkeeping only; ``clock`` gives seconds. Thread-safe: the I/O thread adds
    peers while any thread's send reads them. The vehicle's address (``heard(addr, vehicle=True)``,
    the sender of its latest accepted message) is never pushed out for room, only expired: a
    flood of new (spoofed, unsigned) GCS addresses cannot cut the daemon off from the vehicle."""

    def __init__(self, max_peers: int, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        if max_peers < 1 or not timeout_s > 0:
            raise ValueError("max_peers must be >= 1 and timeout_s > 0")
        self.max_peers = max_peers
        self.timeout_s = timeout_s
        self.clock = clock
        self._heard: OrderedDict[Address, float] = OrderedDict()  # oldest first
        self._lock = threading.Lock()
        self.vehicle: Address | None = None
        self.added = 0
        self.evicted = 0
        self.expired = 0

    def heard(self, addr: Address, vehicle: bool = False) -> bool:
        """``addr`` sent something we accept (from the vehicle); True when it is a new peer."""
        now = self.clock()
        with self._lock:
            if vehicle:
                self.vehicle = addr
            if addr in self._heard:
                self._heard[addr] = now
                self._heard.move_to_end(addr)
                return False
            self._expire(now)
            while len(self._heard) >= self.max_peers:
                old = next((a for a in self._heard if a != self.vehicle), None)
                if old is None:  # only the vehicle is left (max_peers = 1): it goes too
                    old = next(iter(self._heard))
                del self._heard[old]
                self.evicted += 1
                self._log("udpin peer %s:%d dropped: more than %d peers", old[0], old[1], self.max_peers)
            self._heard[addr] = now
            self.added += 1
        self._log("udpin peer %s:%d added", addr[0], addr[1])
        return True

    def active(self) -> list[Address]:
        now = self.clock()
        with self._lock:
            self._expire(now)
            return list(self._heard)

    def __len__(self) -> int:
        return len(self.active())

    def _expire(self, now: float) -> None:
        while self._heard:
            addr, t = next(iter(self._heard.items()))
            if now - t <= self.timeout_s:
                break
            del self._heard[addr]
            self.expired += 1
            self._log("udpin peer %s:%d expired (silent for %.0f s)", addr[0], addr[1], self.timeout_s)

    def _log(self, fmt: str, *args: object) -> None:
        changes = self.added + self.evicted + self.expired
        log.log(logging.INFO if changes <= LOG_CHANGES else logging.DEBUG, fmt, *args)


class PeerUdpIn(mavutil.mavudp):
    """pymavlink's ``udpin`` connection sending to a :class:`PeerSet` (see the module doc).
    ``source_addr`` is the sender of the frame :meth:`recv_msg` returned last."""

    def __init__(self, device: str, peers: PeerSet, source_system: int, source_component: int) -> None:
        self.peers = peers
        self.source_addr: Address | None = None
        self._datagram_addr: Address | None = None
        self._frames = 0
        super().__init__(device, input=True, source_system=source_system, source_component=source_component)

    def recv(self, n: int | None = None) -> bytes:
        try:
            data, addr = self.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b""
            raise
        self._datagram_addr = addr
        return data

    def write(self, buf: bytes) -> None:
        for addr in self.peers.active():
            try:
                self.port.sendto(buf, addr)
            except OSError as exc:  # one unreachable peer must not stop the others
                log.debug("udpin send to %s:%d failed: %s", addr[0], addr[1], exc)

    def reset_parser(self) -> bytes:
        p = self.mav
        left = bytes(p.buf[p.buf_index :])
        p.buf, p.buf_index = bytearray(), 0
        p.expected_length = mavutil.mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        return left

    def recv_msg(self) -> Any:
        self.pre_message()
        if self.mav.buf_len() > 0 and self._frames < MAX_FRAMES_PER_DATAGRAM:
            m = self.mav.parse_char(b"")
            if m is None:  # a frame cut off at the end of the datagram
                left = self.reset_parser()
                m = mavutil.mavlink.MAVLink_bad_data(bytearray(left), "truncated frame")
            return self._out(m)
        if self.mav.buf_len() > 0:
            left = self.reset_parser()
            return self._out(
                mavutil.mavlink.MAVLink_bad_data(
                    bytearray(left[:16]), f"over {MAX_FRAMES_PER_DATAGRAM} frames in one datagram"
                )
            )
        data = self.recv()
        if not data:
            return None
        self._frames = 0
        m = self.mav.parse_char(data)
        if m is None:
            left = self.reset_parser()
            m = mavutil.mavlink.MAVLink_bad_data(bytearray(left), "truncated frame")
        return self._out(m)

    def _out(self, m: Any) -> Any:
        self._frames += 1
        self.source_addr = self._datagram_addr
        self.post_message(m)
        return m


def open_udpin(device: str, peers: PeerSet, source_system: int, source_component: int, dialect: str) -> PeerUdpIn:
    """``device`` is ``HOST:PORT`` (the part after ``udpin:``)."""
    mavutil.set_dialect(dialect)  # what mavutil.mavlink_connection(dialect=...) does
    return PeerUdpIn(device, peers, source_system, source_component)
