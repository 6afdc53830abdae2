"""pymavlink connections for the simulator and the ground station, always MAVLink 2.

``MAVLINK20`` must be in the environment before :mod:`pymavlink.mavutil` picks its dialect;
:mod:`dino_explorer.companion.mavlink` sets it (the one place), and the dialect is re-selected here, so the wire
protocol is 2.0 even when some other module imported pymavlink first.
"""

from __future__ import annotations  # noqa: I001  (MAVLINK20 is set before pymavlink loads)

from typing import Any

import dino_explorer.companion.mavlink  # noqa: F401  (sets MAVLINK20, the one place, before pymavlink loads)
from dino_explorer.companion.errors import UserError

from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    mavutil.set_dialect(mavutil.current_dialect)

mavlink: Any = mavutil.mavlink

SCHEMES = ("udpin", "udpout", "tcp", "tcpin")


def check_url(url: str, what: str) -> str:
    """Validate a ``scheme:host:port`` MAVLink URL (the forms this tool documents)."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in SCHEMES:
        raise UserError(
            f"{what} {url!r} is not a MAVLink URL; use SCHEME:HOST:PORT with SCHEME one of "
            f"{', '.join(SCHEMES)} (e.g. udpin:127.0.0.1:14550)"
        )
    try:
        port = int(parts[2])
    except ValueError:
        raise UserError(f"{what} {url!r}: port {parts[2]!r} is not an integer") from None
    if not 1 <= port <= 65535:
        raise UserError(f"{what} {url!r}: port {port} is out of range [1, 65535]")
    return url


def check_hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise UserError(f"{what} {text!r} must be HOST:PORT (e.g. 127.0.0.1:14560)")
    try:
        p = int(port)
    except ValueError:
        raise UserError(f"{what} {text!r}: port {port!r} is not an integer") from None
    if not 1 <= p <= 65535:
        raise UserError(f"{what} {text!r}: port {p} is out of range [1, 65535]")
    return host, p


def connect(url: str, source_system: int, source_component: int, what: str = "MAVLink link") -> Any:
    """Open ``url`` (e.g. ``udpin:127.0.0.1:14550``) speaking MAVLink 2 as (sysid, compid)."""
    check_url(url, what)
    try:
        conn = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=source_component, autoreconnect=True
        )
    except OSError as exc:
        raise UserError(f"{what} {url}: cannot be opened ({exc.strerror or exc})") from None
    return conn


def drain(conn: Any, limit: int = 1000) -> list[Any]:
    """All messages waiting on a non-blocking link (bounded), ``BAD_DATA`` dropped."""
    out = []
    for _ in range(limit):
        try:
            msg = conn.recv_msg()
        except (OSError, ConnectionError):
            break
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            out.append(msg)
    return out
