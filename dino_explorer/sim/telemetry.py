"""ArduSub-like telemetry encoders: vehicle state -> MAVLink message objects (no I/O).

Each encoder takes the pymavlink ``MAVLink`` object (for the message classes), the world's
:class:`~dino_explorer.sim.world.Pose` and the autopilot clock, and returns one message; the vehicle's links
send them. Units follow the MAVLink common message set.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dino_explorer.sim import thrusters
from dino_explorer.sim.mav import mavlink

EARTH_RADIUS_M = 6_378_137.0

# ArduSub flight modes (custom_mode) and the HEARTBEAT base mode of an armed vehicle in MANUAL
SUB_MODE_MANUAL = 19
BASE_MODE_ARMED_MANUAL = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
)
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
)
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL


@dataclass(frozen=True)
class Origin:
    """Where the dive's local NED origin lies on Earth (the default is in the North Sea)."""

    lat_deg: float = 56.5
    lon_deg: float = 3.2


@dataclass(frozen=True)
class Clock:
    """Autopilot time: ``boot_ms`` now since boot, ``unix_us`` wall time, and ``sample_ms`` the
    boot time of the pose sample being reported (the camera frame on screen)."""

    boot_ms: int
    unix_us: int
    sample_ms: int


def wrap_pi(angle: float) -> float:
    """Angle in [-π, π) (ATTITUDE's yaw range)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def heading_cdeg(yaw: float) -> int:
    return int(round(math.degrees(yaw) * 100.0)) % 36000


def motor_outputs(pose: Any) -> Any:
    fwd, right = thrusters.body_velocity(pose.vx, pose.vy, pose.yaw)
    d = thrusters.demands(fwd, right, pose.vz, pose.rollspeed, pose.pitchspeed, pose.yawspeed)
    return thrusters.mix(d)


def heartbeat(mav: Any, pose: Any, clock: Clock) -> Any:
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_SUBMARINE,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        BASE_MODE_ARMED_MANUAL,
        SUB_MODE_MANUAL,
        mavlink.MAV_STATE_ACTIVE,
    )


def sys_status(mav: Any, pose: Any, clock: Clock) -> Any:
    return mav.sys_status_encode(SENSORS, SENSORS, SENSORS, 150, 15_800, 320, 87, 0, 0, 0, 0, 0, 0)


def system_time(mav: Any, pose: Any, clock: Clock) -> Any:
    return mav.system_time_encode(clock.unix_us, clock.boot_ms)


def attitude(mav: Any, pose: Any, clock: Clock) -> Any:
    return mav.attitude_encode(
        clock.sample_ms,
        pose.roll,
        pose.pitch,
        wrap_pi(pose.yaw),
        pose.rollspeed,
        pose.pitchspeed,
        pose.yawspeed,
    )


def global_position_int(mav: Any, pose: Any, clock: Clock, origin: Origin = Origin()) -> Any:
    lat = origin.lat_deg + math.degrees(pose.x / EARTH_RADIUS_M)
    lon = origin.lon_deg + math.degrees(pose.y / (EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg))))
    alt_mm = int(round(-pose.depth * 1000.0))
    return mav.global_position_int_encode(
        clock.sample_ms,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        alt_mm,
        alt_mm,
        int(round(pose.vx * 100)),
        int(round(pose.vy * 100)),
        int(round(pose.vz * 100)),
        heading_cdeg(pose.yaw),
    )


def vfr_hud(mav: Any, pose: Any, clock: Clock) -> Any:
    speed = math.hypot(pose.vx, pose.vy)
    heave = float(thrusters.demands(0, 0, pose.vz, 0, 0, 0)[3])
    throttle = int(round(50 + 50 * heave))
    return mav.vfr_hud_encode(speed, speed, heading_cdeg(pose.yaw) // 100, throttle, -pose.depth, -pose.vz)


def servo_output_raw(mav: Any, pose: Any, clock: Clock) -> Any:
    pwm = thrusters.pwm(motor_outputs(pose))
    return mav.servo_output_raw_encode((clock.boot_ms * 1000) & 0xFFFFFFFF, 0, *pwm)


def autopilot_version(mav: Any, pose: Any, clock: Clock) -> Any:
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    )
    return mav.autopilot_version_encode(caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)


Encoder = Callable[[Any, Any, Clock], Any]

# message id -> (encoder, default interval in s; None = only on request)
ENCODERS: dict[int, tuple[Encoder, float | None]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: (heartbeat, 1.0),
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: (sys_status, 1.0),
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: (system_time, 1.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE: (attitude, 0.1),
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (global_position_int, 0.2),
    mavlink.MAVLINK_MSG_ID_VFR_HUD: (vfr_hud, 0.25),
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (servo_output_raw, 0.2),
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (autopilot_version, None),
}
