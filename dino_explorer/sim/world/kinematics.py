"""Vehicle kinematics of the synthetic dive: commanded profiles -> per-frame poses.

The vehicle transects north at the cruise speed, with small natural wobbles (heading wander,
roll/pitch rocking, depth bobbing, speed ripple). Distractor maneuvers are added on top:

* ``yaw_turn``: heading out by ``A`` and back, ``Δψ = A sin²(πτ)``;
* ``sway``: lateral burst ``v = V sin(πτ)`` (towards the track centre line when off it);
* ``surge``: extra forward speed ``u += U sin(πτ)``;
* ``heave``: down and back up, ``Δdepth = D sin²(πτ)``;
* ``drift``: slow lateral drift ``v = V sin(πτ)`` with a heading drift ``Δψ = A sin²(πτ)``,

with ``τ = (t - start) / duration``. Body velocities (surge ``u``, sway ``v``) are rotated by the
heading into the world and integrated with the trapezoid rule, so positions and velocities agree.

Reported quantities (see :class:`Pose`): position ``x`` north, ``y`` east, ``depth`` (m, down
positive); ``roll``, ``pitch``, ``yaw`` (rad, ZYX Euler, yaw clockwise from north seen from
above, unwrapped); ``vx, vy, vz`` the NED world-frame velocity (m/s, as MAVLink
LOCAL_POSITION_NED); ``rollspeed, pitchspeed, yawspeed`` the body-frame angular rates
``p, q, r`` (rad/s, as MAVLink ATTITUDE), from the Euler-angle rates by the standard kinematic
transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dino_explorer.sim.world.scenario import Scenario


@dataclass(frozen=True)
class Pose:
    t_s: float
    x: float
    y: float
    depth: float
    roll: float
    pitch: float
    yaw: float
    vx: float
    vy: float
    vz: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float


POSE_FIELDS: tuple[str, ...] = tuple(Pose.__dataclass_fields__)


@dataclass(frozen=True)
class Maneuver:
    """One scripted distractor maneuver; ``amplitude`` is in the kind's unit (rad, m/s, m)."""

    kind: str
    start_s: float
    end_s: float
    amplitude: float
    sign: float = 1.0
    extra: float = 0.0  # drift: heading amplitude (rad)


@dataclass
class Track:
    """Per-frame vehicle state arrays (length ``n``)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    depth: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray = field(init=False)
    vy: np.ndarray = field(init=False)
    vz: np.ndarray = field(init=False)
    p: np.ndarray = field(init=False)
    q: np.ndarray = field(init=False)
    r: np.ndarray = field(init=False)

    def pose(self, i: int) -> Pose:
        return Pose(*(float(a[i]) for a in self.columns()))

    def columns(self) -> tuple[np.ndarray, ...]:
        return (
            self.t,
            self.x,
            self.y,
            self.depth,
            self.roll,
            self.pitch,
            self.yaw,
            self.vx,
            self.vy,
            self.vz,
            self.p,
            self.q,
            self.r,
        )

    @property
    def position(self) -> np.ndarray:
        return np.stack([self.x, self.y, self.depth], -1)


def _tau(t: np.ndarray, m: Maneuver) -> tuple[np.ndarray, np.ndarray]:
    tau = (t - m.start_s) / (m.end_s - m.start_s)
    inside = (tau >= 0.0) & (tau <= 1.0)
    return np.clip(tau, 0.0, 1.0), inside


def body_rates(
    roll: np.ndarray, pitch: np.ndarray, droll: np.ndarray, dpitch: np.ndarray, dyaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Euler-angle rates -> body angular rates (p, q, r)."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    p = droll - dyaw * sp
    q = dpitch * cr + dyaw * cp * sr
    r = -dpitch * sr + dyaw * cp * cr
    return p, q, r


class Kinematics:
    """Builds a :class:`Track` from the scenario, a seed stream and a list of maneuvers."""

    def __init__(self, scn: Scenario, n_frames: int, fps: float, rng: np.random.Generator) -> None:
        self.scn = scn
        self.fps = fps
        self.t = np.arange(n_frames) / fps
        # natural wobbles: fixed per dive
        ph = rng.uniform(0, 2 * math.pi, 6)
        t = self.t
        self._yaw0 = 0.03 * np.sin(2 * math.pi * t / 41.0 + ph[0])
        self._roll0 = 0.015 * np.sin(2 * math.pi * t / 6.3 + ph[1])
        self._pitch0 = 0.02 * np.sin(2 * math.pi * t / 8.1 + ph[2])
        self._depth0 = 0.05 * np.sin(2 * math.pi * t / 11.0 + ph[3])
        self._u0 = scn.dive.cruise_speed_mps * (1.0 + 0.05 * np.sin(2 * math.pi * t / 17.0 + ph[4]))

    def nominal_speed(self) -> float:
        return self.scn.dive.cruise_speed_mps

    def _commands(self, maneuvers: list[Maneuver]) -> tuple[np.ndarray, ...]:
        t = self.t
        yaw, u, v = self._yaw0.copy(), self._u0.copy(), np.zeros_like(t)
        ddepth = self._depth0.copy()
        for m in maneuvers:
            tau, inside = _tau(t, m)
            s = np.where(inside, np.sin(math.pi * tau), 0.0)
            if m.kind == "yaw_turn":
                yaw += m.sign * m.amplitude * s**2
            elif m.kind == "sway":
                v += m.sign * m.amplitude * s
            elif m.kind == "surge":
                u += m.amplitude * s
            elif m.kind == "heave":
                ddepth += m.amplitude * s**2
            elif m.kind == "drift":
                v += m.sign * m.amplitude * s
                yaw += m.sign * m.extra * s**2
            else:  # pragma: no cover - kinds come from the scenario schema
                raise ValueError(f"unknown maneuver kind {m.kind!r}")
        return yaw, u, v, ddepth

    def lateral_position(self, maneuvers: list[Maneuver]) -> np.ndarray:
        yaw, u, v, _ = self._commands(maneuvers)
        ve = u * np.sin(yaw) + v * np.cos(yaw)
        return self._integrate(ve)

    def _integrate(self, vel: np.ndarray) -> np.ndarray:
        out = np.zeros_like(vel)
        out[1:] = np.cumsum(0.5 * (vel[1:] + vel[:-1])) / self.fps
        return out

    def track(self, maneuvers: list[Maneuver]) -> Track:
        yaw, u, v, ddepth = self._commands(maneuvers)
        vn = u * np.cos(yaw) - v * np.sin(yaw)
        ve = u * np.sin(yaw) + v * np.cos(yaw)
        depth = self.scn.dive.seabed_depth_m - self.scn.dive.altitude_m + ddepth
        tr = Track(
            self.t, self._integrate(vn), self._integrate(ve), depth, self._roll0.copy(), self._pitch0.copy(), yaw
        )
        dt = 1.0 / self.fps
        tr.vx, tr.vy = vn, ve
        tr.vz = np.gradient(depth, dt) if len(depth) > 1 else np.zeros_like(depth)
        grad = (lambda a: np.gradient(a, dt)) if len(depth) > 1 else np.zeros_like
        tr.p, tr.q, tr.r = body_rates(tr.roll, tr.pitch, grad(tr.roll), grad(tr.pitch), grad(yaw))
        return tr
