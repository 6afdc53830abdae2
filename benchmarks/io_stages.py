"""The two output stages timed per analysis step, through the daemon's own code.

MAVLink encode: the per-step ``NAMED_VALUE_FLOAT`` surprise value (and a ``STATUSTEXT`` per
trigger) from :mod:`companion.mavlink.messages`, packed to wire bytes by pymavlink (what a sink
writes). Uplink encode: the frame through :class:`companion.uplink.ring.H264Encoder` (libx264,
the encoder whose packets feed both the ring buffer and the RTP stream).
"""

from __future__ import annotations

import numpy as np

from companion.engine import StepResult


class MavlinkEncodeStage:
    def __init__(self, system: int = 1, component: int = 191) -> None:
        import companion.mavlink  # noqa: F401  (selects MAVLink 2 before pymavlink loads)
        from pymavlink.dialects.v20 import common as mav

        self._mav = mav.MAVLink(None, srcSystem=system, srcComponent=component)

    def __call__(self, r: StepResult) -> int:
        """Encode the step's messages; returns the number of wire bytes."""
        from companion.mavlink.messages import named_value_float, statustext, trigger_text

        n = len(named_value_float("surprise", r.s_comp, int(r.t_s * 1000)).pack(self._mav))
        for k, tr in enumerate(r.triggers):
            n += len(statustext(trigger_text(r.index * 10 + k, tr.score, tr.threshold)).pack(self._mav))
        return n


class UplinkEncodeStage:
    def __init__(self, width: int, height: int, fps: float, bitrate: int = 2_000_000) -> None:
        from companion.uplink.ring import H264Encoder

        self._enc = H264Encoder(width, height, fps, bitrate)

    def __call__(self, frame_rgb: np.ndarray, t_s: float) -> int:
        """Encode one frame; returns the number of encoded bytes produced."""
        return sum(len(p.data) for p in self._enc.encode(frame_rgb, t_s))
