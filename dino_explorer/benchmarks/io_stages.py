"""The two output stages timed per analysis step, through the daemon's own code.

MAVLink encode: the per-step ``NAMED_VALUE_FLOAT`` surprise value (and a ``STATUSTEXT`` per
trigger) from :mod:`dino_explorer.companion.mavlink.messages`, packed to wire bytes by pymavlink (what a sink
writes). Uplink encode: the frame through the daemon's video output (the ring of raw frames,
and the libx264 encode and RTP send when it goes up).
"""

from __future__ import annotations

import numpy as np

from dino_explorer.companion.engine import StepResult


class MavlinkEncodeStage:
    def __init__(self, system: int = 1, component: int = 191) -> None:
        from pymavlink.dialects.v20 import common as mav

        import dino_explorer.companion.mavlink  # noqa: F401  (selects MAVLink 2 before pymavlink loads)

        self._mav = mav.MAVLink(None, srcSystem=system, srcComponent=component)

    def __call__(self, r: StepResult) -> int:
        """Encode the step's messages; returns the number of wire bytes."""
        from dino_explorer.companion.mavlink.messages import named_value_float, statustext, trigger_text

        n = len(named_value_float("surprise", r.s_comp, int(r.t_s * 1000)).pack(self._mav))
        for k, tr in enumerate(r.triggers):
            n += len(statustext(trigger_text(r.index * 10 + k, tr.score, tr.threshold)).pack(self._mav))
        return n


class UplinkEncodeStage:
    """The daemon's video output of one camera frame (:class:`dino_explorer.companion.uplink.video_out.VideoOut`:
    rate policy, ring of raw frames, H.264 encode and RTP to a loopback receiver when the frame
    goes up), with its defaults."""

    def __init__(self, width: int, height: int, fps: float) -> None:
        import tempfile
        from pathlib import Path

        from dino_explorer.benchmarks.daemon_rate import UdpSink
        from dino_explorer.companion.config import ClipsConfig, UplinkConfig
        from dino_explorer.companion.uplink.video_out import VideoOut

        self._tmp = tempfile.TemporaryDirectory(prefix="bench-uplink-")
        self._sink = UdpSink()
        tmp = Path(self._tmp.name)
        self._out = VideoOut(
            UplinkConfig(host="127.0.0.1", port=self._sink.port),
            ClipsConfig(),
            tmp / "clips",
            tmp / "uplink.sdp",
            fps,
            (width, height),
        )
        self._k = 0

    def __call__(self, frame_rgb: np.ndarray, t_s: float) -> bool:
        """Offer one frame; returns whether it went up live."""
        self._k += 1
        return self._out.frame(self._k - 1, t_s, frame_rgb)

    def close(self) -> None:
        try:
            self._out.close()
        finally:
            self._sink.close()
            self._tmp.cleanup()
