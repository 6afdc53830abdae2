"""MAVLink side of the daemon: link (I/O), pure message encoders, command handling, telemetry,
the daemon's wiring of them (vehicle), and the input guards: field checks (validate), source
control and drop counts (guard), MAVLink 2 signing (signing), the bounded udpin peer set (peers).

``MAVLINK20`` is set before pymavlink is imported anywhere in this package so the wire
protocol is MAVLink 2.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
