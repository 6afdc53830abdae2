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
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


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


def udp_bound(port: int) -> bool:
    """Some process has a UDP socket bound to ``port`` (read from /proc/net: a probe bind
    could take the port from the process that is about to bind it)."""
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local = line.split()[1]  # "0100007F:1F90": address:port, hex
            if int(local.rsplit(":", 1)[1], 16) == port:
                return True
    return False
