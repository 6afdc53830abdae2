"""Vehicle telemetry for the motion cue and for event poses (pure bookkeeping, no I/O).

The telemetry cue is the vehicle's body angular rates ``(rollspeed, pitchspeed, yawspeed)``
from MAVLink ``ATTITUDE`` (rad/s), linearly interpolated to the analysis frame's time and
scaled as ``clip(rate / rate_scale_rad_s, -1, 1)`` (default scale π: ±180 °/s -> ±1). Times are
the daemon's clock at reception (seconds since start), the same clock the camera frames use.
When no sample lies within ``max_gap_s`` of the frame time the cue is zeros and ``valid`` is
False: absent telemetry is never an error.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

TELEMETRY_DIMS = 3


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) -> quaternion (w, x, y, z), MAVLink's order."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def interpolate_rates(times: np.ndarray, rates: np.ndarray, t: float) -> np.ndarray:
    """Rates (N, 3) sampled at ``times`` (N,), linearly interpolated at ``t`` (held at the ends)."""
    return np.array([np.interp(t, times, rates[:, k]) for k in range(rates.shape[1])])


def scale_rates(rates: np.ndarray, scale: float) -> np.ndarray:
    return np.clip(np.asarray(rates, np.float64) / scale, -1.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class TelemetryCue:
    values: np.ndarray  # (3,) float32, scaled
    valid: bool


@dataclass(frozen=True)
class Position:
    lat: int  # degE7
    lon: int
    alt_mm: int
    relative_alt_mm: int
    t_s: float


class AttitudeBuffer:
    """Recent ATTITUDE samples; cue at a frame time; latest attitude quaternion."""

    def __init__(self, rate_scale_rad_s: float = math.pi, max_gap_s: float = 1.0, maxlen: int = 512) -> None:
        self.scale = rate_scale_rad_s
        self.max_gap_s = max_gap_s
        self._t: deque[float] = deque(maxlen=maxlen)
        self._r: deque[tuple[float, float, float]] = deque(maxlen=maxlen)
        self._euler: tuple[float, float, float] | None = None
        self._euler_t = -math.inf
        self.position: Position | None = None

    def push_attitude(
        self, t_s: float, roll: float, pitch: float, yaw: float, rollspeed: float, pitchspeed: float, yawspeed: float
    ) -> None:
        if self._t and t_s < self._t[-1]:
            return  # out of order: ignore
        if not all(math.isfinite(v) for v in (t_s, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed)):
            return  # the link drops these first; a NaN here would poison the cue
        self._t.append(t_s)
        self._r.append((rollspeed, pitchspeed, yawspeed))
        self._euler, self._euler_t = (roll, pitch, yaw), t_s

    def push_position(self, t_s: float, lat: int, lon: int, alt_mm: int, relative_alt_mm: int) -> None:
        self.position = Position(lat, lon, alt_mm, relative_alt_mm, t_s)

    def cue(self, t_s: float) -> TelemetryCue:
        if not self._t:
            return TelemetryCue(np.zeros(TELEMETRY_DIMS, np.float32), False)
        times = np.fromiter(self._t, np.float64)
        nearest = float(np.min(np.abs(times - t_s)))
        if nearest > self.max_gap_s:
            return TelemetryCue(np.zeros(TELEMETRY_DIMS, np.float32), False)
        rates = interpolate_rates(times, np.asarray(self._r, np.float64), t_s)
        return TelemetryCue(scale_rates(rates, self.scale), True)

    def quaternion(self, t_s: float, max_age_s: float = 2.0) -> tuple[float, float, float, float] | None:
        if self._euler is None or abs(t_s - self._euler_t) > max_age_s:
            return None
        return euler_to_quaternion(*self._euler)

    def position_at(self, t_s: float, max_age_s: float = 5.0) -> Position | None:
        p = self.position
        return p if p is not None and abs(t_s - p.t_s) <= max_age_s else None
