"""How much of the companion's MAVLink output strangers get on a ``udpin`` port.

N sockets on loopback each send one datagram of random bytes to the port; then for 2 s the
port's owner sends HEARTBEAT at 20 Hz and we count the packets those N sockets receive:
plain pymavlink ``udpin`` (every address that ever wrote gets everything) against the daemon's
link (``dino_explorer.companion.mavlink.peers``: only peers that sent an acceptable message).

    .venv/bin/python -m dino_explorer.benchmarks.mavlink_udpin_peers [N]
"""

from __future__ import annotations  # noqa: I001  (MAVLINK20 is set before pymavlink loads)

import os
import socket
import sys
import threading
import time

import dino_explorer.companion.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink loads)
from pymavlink import mavutil

from dino_explorer.companion.config import MavlinkConfig
from dino_explorer.companion.mavlink import messages
from dino_explorer.companion.mavlink.link import MavLink

HZ, SECONDS = 20.0, 2.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plain_pymavlink(port: int, stop: threading.Event) -> None:
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=192)
    next_hb = 0.0
    while not stop.is_set():
        if time.monotonic() >= next_hb:
            next_hb = time.monotonic() + 1.0 / HZ
            conn.mav.send(messages.heartbeat())
        conn.recv_match(blocking=True, timeout=0.01)
    conn.close()


def received_by_strangers(kind: str, n: int) -> int:
    port = free_port()
    stop = threading.Event()
    if kind == "pymavlink":
        th = threading.Thread(target=plain_pymavlink, args=(port, stop), daemon=True)
        th.start()
    else:
        link = MavLink(MavlinkConfig(connection=f"udpin:127.0.0.1:{port}", heartbeat_hz=HZ))
        link.start()
    time.sleep(0.3)
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        s.sendto(os.urandom(30), ("127.0.0.1", port))
        socks.append(s)
    time.sleep(SECONDS)
    got = 0
    for s in socks:
        while True:
            try:
                s.recv(65536)
                got += 1
            except BlockingIOError:
                break
        s.close()
    if kind == "pymavlink":
        stop.set()
        th.join(1.0)
    else:
        link.stop()
    return got


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    for kind in ("pymavlink", "daemon link"):
        print(
            f"{kind}: {n} junk senders received {received_by_strangers(kind, n)} packets in {SECONDS:.0f} s "
            f"(HEARTBEAT at {HZ:.0f} Hz)"
        )


if __name__ == "__main__":
    main()
