"""Thruster outputs of a BlueROV2 Heavy (ArduSub frame ``vectored_6dof``), as pure functions.

The commanded motion (body-frame surge/sway/heave velocities and yaw/pitch/roll rates, from the
world's pose) is scaled to pilot demands in [-1, 1] and mixed with ArduSub's motor factors
(``AP_Motors6DOF``, ``SUB_FRAME_VECTORED_6DOF``); PWM = 1500 µs ± 400 µs, the range ArduSub
drives the BlueRobotics Basic ESCs with.
"""

from __future__ import annotations

import math

import numpy as np

PWM_NEUTRAL = 1500
PWM_SPAN = 400
N_THRUSTERS = 8

# rows: motors 1..8; columns: roll, pitch, yaw, throttle (heave), forward, lateral
MOTOR_FACTORS = np.array(
    [
        [0.0, 0.0, 1.0, 0.0, -1.0, 1.0],
        [0.0, 0.0, -1.0, 0.0, -1.0, -1.0],
        [0.0, 0.0, -1.0, 0.0, 1.0, 1.0],
        [0.0, 0.0, 1.0, 0.0, 1.0, -1.0],
        [1.0, -1.0, 0.0, -1.0, 0.0, 0.0],
        [-1.0, -1.0, 0.0, -1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0, -1.0, 0.0, 0.0],
        [-1.0, 1.0, 0.0, -1.0, 0.0, 0.0],
    ]
)

# full-scale demand: the speed / rate at which a BlueROV2 runs its thrusters at full throttle
MAX_SURGE_MS = 1.0
MAX_SWAY_MS = 0.7
MAX_HEAVE_MS = 0.7
MAX_YAW_RADS = math.radians(90.0)
MAX_PITCH_ROLL_RADS = math.radians(60.0)


def body_velocity(vx_n: float, vy_e: float, yaw: float) -> tuple[float, float]:
    """Rotate a north/east velocity into (forward, right) in the body frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx_n + s * vy_e, -s * vx_n + c * vy_e


def demands(
    forward_ms: float,
    lateral_ms: float,
    down_ms: float,
    rollspeed: float,
    pitchspeed: float,
    yawspeed: float,
) -> np.ndarray:
    """Pilot demands (roll, pitch, yaw, throttle-up, forward, lateral), each clipped to [-1, 1]."""
    d = np.array(
        [
            rollspeed / MAX_PITCH_ROLL_RADS,
            pitchspeed / MAX_PITCH_ROLL_RADS,
            yawspeed / MAX_YAW_RADS,
            -down_ms / MAX_HEAVE_MS,
            forward_ms / MAX_SURGE_MS,
            lateral_ms / MAX_SWAY_MS,
        ]
    )
    return np.clip(d, -1.0, 1.0)


def mix(demand: np.ndarray) -> np.ndarray:
    """Per-motor output in [-1, 1]: factors · demand, scaled down together when any saturates."""
    out = MOTOR_FACTORS @ np.asarray(demand, dtype=np.float64)
    peak = float(np.max(np.abs(out))) if out.size else 0.0
    return out / peak if peak > 1.0 else out


def pwm(outputs: np.ndarray) -> list[int]:
    """Motor outputs in [-1, 1] to servo PWM in µs."""
    o = np.clip(np.asarray(outputs, dtype=np.float64), -1.0, 1.0)
    return [int(round(PWM_NEUTRAL + PWM_SPAN * v)) for v in o]
