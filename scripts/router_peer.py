#!/usr/bin/env python3
"""A MAVLink peer that plays BlueOS's router for the extension's checks (blueos/run-local.sh,
scripts/check-arm64.sh): a TCP server on 127.0.0.1:PORT, as BlueOS's 127.0.0.1:5777, with an
autopilot HEARTBEAT of system SYSID at 1 Hz. Passes (exit 0) once it heard the daemon's HEARTBEAT
(SYSID/192), its camera component's (SYSID/105) and 3 NAMED_VALUE_FLOATs, within TIMEOUT s.

usage: router_peer.py PORT SYSID [TIMEOUT]
"""

from __future__ import annotations

import sys
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav


def main() -> int:
    if len(sys.argv) not in (3, 4):
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    port, sysid = int(sys.argv[1]), int(sys.argv[2])
    timeout = float(sys.argv[3]) if len(sys.argv) == 4 else 600.0
    wanted = {(sysid, 192), (sysid, 105)}
    conn = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=sysid, dialect="common")
    seen: set[tuple[int, int]] = set()
    named, end, next_hb = 0, time.monotonic() + timeout, 0.0
    while time.monotonic() < end and not (wanted <= seen and named >= 3):
        if time.monotonic() >= next_hb:
            next_hb = time.monotonic() + 1.0
            try:
                conn.mav.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
            except OSError:
                pass  # no daemon connected yet
        try:
            m = conn.recv_match(blocking=True, timeout=0.1)
        except OSError:
            m = None
        if m is None:
            continue
        if m.get_type() == "HEARTBEAT":
            seen.add((m.get_srcSystem(), m.get_srcComponent()))
        elif m.get_type() == "NAMED_VALUE_FLOAT":
            named += 1
    print(f"router peer heard HEARTBEATs from {sorted(seen)} and {named} NAMED_VALUE_FLOAT")
    return 0 if wanted <= seen and named >= 3 else 1


if __name__ == "__main__":
    sys.exit(main())
