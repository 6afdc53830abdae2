"""Loopback ports for tests: chosen by the OS (port 0), never a fixed number.

Where a peer takes a bound socket, a test binds port 0 itself. Where a peer (the daemon, ffmpeg,
MAVProxy) only takes a number, these ask the OS for an ephemeral port and hand it over; the
kernel cycles through its ephemeral range, so the port is not handed out again at once.
"""

from __future__ import annotations

import socket
from pathlib import Path

HOST = "127.0.0.1"


def free_udp_port() -> int:
    return free_udp_ports(1)[0]


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct ephemeral UDP ports (all bound at once while chosen, so none repeats)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind((HOST, 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def free_rtp_port(tries: int = 200) -> int:
    """An even ephemeral UDP port whose successor is free too (RTP on it, RTCP on the next)."""
    for _ in range(tries):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((HOST, 0))
            port = s.getsockname()[1]
            if port % 2 or port + 1 > 65535:
                continue
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rtcp:
                try:
                    rtcp.bind((HOST, port + 1))
                except OSError:
                    continue
            return port
    raise AssertionError(f"no free even UDP port pair on {HOST} in {tries} tries")


def _udp_sockets(port: int) -> list[list[str]]:
    """The /proc/net rows of the UDP sockets bound to ``port`` (read there: a probe bind could
    take the port from the process that is about to bind it)."""
    rows = []
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()  # local "0100007F:1F90" (address:port, hex), ..., "tx:rx" queue bytes
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                rows.append(fields)
    return rows


def udp_bound(port: int) -> bool:
    """Some process has a UDP socket bound to ``port``."""
    return bool(_udp_sockets(port))


def udp_unread(port: int) -> int:
    """Bytes waiting unread in the receive queues of the UDP sockets bound to ``port``."""
    return sum(int(f[4].split(":")[1], 16) for f in _udp_sockets(port))
