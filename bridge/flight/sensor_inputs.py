"""MAVLink messages -> estimator readings (paper frame), and the cable sensor's input.

What a companion gets on a real airframe, turned into :class:`Reading` objects for
:class:`~quadpayload.bridge.estimation.PayloadEstimator`: PX4's estimate of the quad
(LOCAL_POSITION_NED, ODOMETRY, ATTITUDE, ATTITUDE_QUATERNION), the IMU (HIGHRES_IMU), the
ESCs' measured speeds (ESC_STATUS) and the cable encoder (the dialect's CABLE_SENSOR). Every
reading carries the message's own sample time (``time_usec`` / ``time_boot_ms``) on the
vehicle's clock; the frames flip with P = diag(1, -1, -1) (NED/FRD on the wire, NWU/FLU in the
paper). A message with a missing field yields nothing (counted by the caller); non-finite and
out-of-range values are the estimator's to refuse and count.

The quaternion -> Euler conversion is written out here: pymavlink's ``QuaternionBase.euler``
costs about 150 us a call, more than the whole estimator update the loop can afford.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from quadpayload.bridge.estimation import (
    ACCEL,
    ATTITUDE,
    BODY_RATES,
    CABLE,
    QUAD_POS,
    QUAD_VEL,
    Reading,
    SensorNoise,
)

#: Source names the estimator keeps its per-sensor bookkeeping under.
POSITION, ATTITUDE_SENSOR, CABLE_SENSOR, IMU = "position", "attitude", "cable", "imu"

#: MAV_FRAME_BODY_FRD: ODOMETRY's velocity frame as PX4 sends it.
_MAV_FRAME_BODY_FRD = 12
_MAV_FRAME_LOCAL_NED = 1


def _get(msg: Any, name: str) -> Any:
    return msg[name] if isinstance(msg, Mapping) else getattr(msg, name)


def sample_time_s(msg: Any) -> float:
    """The message's sample time on the vehicle clock, s (``time_usec`` or ``time_boot_ms``)."""
    t_usec = msg.get("time_usec") if isinstance(msg, Mapping) else getattr(msg, "time_usec", None)
    if t_usec is not None:
        return int(t_usec) * 1e-6
    return int(_get(msg, "time_boot_ms")) * 1e-3


def euler_from_quaternion(q: Any) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a Hamilton quaternion (w, x, y, z), Z-Y-X, rad."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        return math.nan, math.nan, math.nan
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _rotation_ned_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    sr, cr, sp, cp, sy, cy = (math.sin(roll), math.cos(roll), math.sin(pitch),
                              math.cos(pitch), math.sin(yaw), math.cos(yaw))  # fmt: skip
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


def _attitude_z(roll: float, pitch: float, yaw: float, p: float, q: float, r: float) -> np.ndarray:
    return np.array([roll, -pitch, -yaw, p, -q, -r])


def position_reading(msg: Any, noise: SensorNoise) -> Reading:
    """LOCAL_POSITION_NED -> quad position and velocity (NWU)."""
    x, y, z, vx, vy, vz = (float(_get(msg, n)) for n in ("x", "y", "z", "vx", "vy", "vz"))
    std = np.array([noise.position_m] * 3 + [noise.velocity_m_s] * 3)
    return Reading(POSITION, sample_time_s(msg), (QUAD_POS, QUAD_VEL),
                   np.array([x, -y, -z, vx, -vy, -vz]), std)  # fmt: skip


def attitude_reading(msg: Any, noise: SensorNoise) -> Reading:
    """ATTITUDE -> Euler angles and body rates (paper frame)."""
    vals = (float(_get(msg, n)) for n in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed",
                                             "yawspeed"))  # fmt: skip
    std = np.array([noise.attitude_rad] * 3 + [noise.body_rate_rad_s] * 3)
    return Reading(ATTITUDE_SENSOR, sample_time_s(msg), (ATTITUDE, BODY_RATES),
                   _attitude_z(*vals), std)  # fmt: skip


def attitude_quaternion_reading(msg: Any, noise: SensorNoise) -> Reading:
    """ATTITUDE_QUATERNION -> Euler angles and body rates (paper frame)."""
    q = [float(_get(msg, n)) for n in ("q1", "q2", "q3", "q4")]
    rates = (float(_get(msg, n)) for n in ("rollspeed", "pitchspeed", "yawspeed"))
    std = np.array([noise.attitude_rad] * 3 + [noise.body_rate_rad_s] * 3)
    return Reading(ATTITUDE_SENSOR, sample_time_s(msg), (ATTITUDE, BODY_RATES),
                   _attitude_z(*euler_from_quaternion(q), *rates), std)  # fmt: skip


def odometry_readings(msg: Any, noise: SensorNoise) -> list[Reading]:
    """ODOMETRY (pose in LOCAL_NED, velocity in BODY_FRD or LOCAL_NED) -> two readings:
    quad position and velocity (NWU), and attitude with body rates."""
    t = sample_time_s(msg)
    roll, pitch, yaw = euler_from_quaternion(_get(msg, "q"))
    rates = [float(_get(msg, n)) for n in ("rollspeed", "pitchspeed", "yawspeed")]
    v = np.array([float(_get(msg, n)) for n in ("vx", "vy", "vz")])
    if int(_get(msg, "child_frame_id")) == _MAV_FRAME_BODY_FRD:
        v = _rotation_ned_frd(roll, pitch, yaw) @ v
    x, y, z = (float(_get(msg, n)) for n in ("x", "y", "z"))
    pos_std = np.array([noise.position_m] * 3 + [noise.velocity_m_s] * 3)
    att_std = np.array([noise.attitude_rad] * 3 + [noise.body_rate_rad_s] * 3)
    return [
        Reading(POSITION, t, (QUAD_POS, QUAD_VEL), np.array([x, -y, -z, v[0], -v[1], -v[2]]),
                pos_std),
        Reading(ATTITUDE_SENSOR, t, (ATTITUDE, BODY_RATES),
                _attitude_z(roll, pitch, yaw, *rates), att_std),
    ]  # fmt: skip


def imu_reading(msg: Any, noise: SensorNoise) -> Reading:
    """HIGHRES_IMU -> the accelerometer's specific force (FLU)."""
    ax, ay, az = (float(_get(msg, n)) for n in ("xacc", "yacc", "zacc"))
    return Reading(IMU, sample_time_s(msg), (ACCEL,), np.array([ax, -ay, -az]),
                   np.full(3, noise.specific_force_m_s2))  # fmt: skip


def cable_reading(msg: Any, noise: SensorNoise) -> Reading:
    """CABLE_SENSOR -> the encoder angles (FRD joint angles, as the sensor defines them).

    Invalid (refused by the estimator, counted) when the sensor clears status bit 0, when
    ``counts_per_rev`` is 0, or when an angle disagrees with its raw count by more than one
    count (a corrupted reading). The noise is the configured one combined with the
    quantization (one count / sqrt(12)).
    """
    ax, ay = float(_get(msg, "angle_x")), float(_get(msg, "angle_y"))
    cpr = int(_get(msg, "counts_per_rev"))
    valid = bool(int(_get(msg, "status")) & 1) and cpr > 0
    q = 2.0 * math.pi / cpr if cpr > 0 else math.inf
    if valid:
        for angle, count in ((ax, _get(msg, "count_x")), (ay, _get(msg, "count_y"))):
            if not abs(angle - int(count) * q) <= q:
                valid = False
    std = math.hypot(noise.cable_angle_rad, q / math.sqrt(12.0)) if valid else 1.0
    return Reading(CABLE_SENSOR, sample_time_s(msg), (CABLE,), np.array([ax, ay]),
                   np.full(2, std), valid=valid)  # fmt: skip


def esc_speeds_rad_s(msg: Any, model_order: tuple[int, ...]) -> np.ndarray:
    """ESC_STATUS rpm (PX4 motor order) -> rotor speeds in model order, rad/s."""
    rpm = list(_get(msg, "rpm"))
    return np.array([float(rpm[i]) for i in model_order]) * (2.0 * math.pi / 60.0)


# ------------------------------------------------------------------ the cable sensor
class CableSensorInput(Protocol):
    """Where the cable-angle readings come from (``--cable-sensor``).

    A source either finds its readings among the vehicle's MAVLink messages
    (:meth:`from_message`) or has its own device to read (:meth:`poll`, called every control
    step); it returns nothing it does not own.
    """

    name: str

    def from_message(self, msg: Any) -> Reading | None: ...

    def poll(self) -> list[Reading]: ...


@dataclass
class NoCableSensor:
    """No cable sensor fitted: the swing is estimated from the quad's motion alone."""

    name: str = "none"

    def from_message(self, msg: Any) -> Reading | None:
        return None

    def poll(self) -> list[Reading]:
        return []


@dataclass
class MavlinkCableSensor:
    """CABLE_SENSOR messages from the vehicle's peripheral component (MAV_COMP_ID 158).

    Parameters
    ----------
    noise
        Configured encoder noise (quantization is added from each message).
    system_id, component_id
        Only messages from this system (None: any) and component are taken.
    """

    noise: SensorNoise
    system_id: int | None = None
    component_id: int = 158
    name: str = "mavlink"

    def from_message(self, msg: Any) -> Reading | None:
        if msg.get_type() != "CABLE_SENSOR" or msg.get_srcComponent() != self.component_id:
            return None
        if self.system_id is not None and msg.get_srcSystem() != self.system_id:
            return None
        return cable_reading(msg, self.noise)

    def poll(self) -> list[Reading]:
        return []


CABLE_SENSORS: dict[str, Callable[..., CableSensorInput]] = {
    "none": lambda noise, system_id=None: NoCableSensor(),
    "mavlink": lambda noise, system_id=None: MavlinkCableSensor(noise, system_id),
}


#: Message -> reading converters for the quad's own telemetry.
CONVERTERS: dict[str, Callable[[Any, SensorNoise], Reading | list[Reading]]] = {
    "LOCAL_POSITION_NED": position_reading,
    "ATTITUDE": attitude_reading,
    "ATTITUDE_QUATERNION": attitude_quaternion_reading,
    "ODOMETRY": odometry_readings,
    "HIGHRES_IMU": imu_reading,
}
