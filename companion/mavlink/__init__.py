"""MAVLink side of the daemon: link (I/O), pure message encoders, command handling, telemetry.

``MAVLINK20`` is set before pymavlink is imported anywhere in this package so the wire
protocol is MAVLink 2.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
