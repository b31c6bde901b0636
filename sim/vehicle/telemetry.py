"""Paper-frame plant state -> MAVLink telemetry: pure functions, plus the stream schedule.

Frames (DESIGN.md): the plant lives in the paper frame (world NWU, body FLU); MAVLink in
NED / FRD. Both flips are P = diag(1, -1, -1), so ``p_ned = P p_nwu`` and
``(roll, pitch, yaw) = (phi, -theta, -psi)``. ATTITUDE's rates are body rates (FRD),
``P W(phi, theta) [phi', theta', psi']`` with W of the paper's eq. (1), not Euler-angle rates.

LOCAL_POSITION_NED, ODOMETRY and GLOBAL_POSITION_INT describe the quadcopter, at
``xi_Q = xi_P + Lr rho`` with ``rho = [-sin b, -cos a cos b, sin a cos b]`` (NWU); the
payload travels in the dialect's PAYLOAD_STATE. Every message built from one
:class:`Snapshot` carries the same physics instant.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadpayload.sim.plant.kinematics import (  # noqa: F401 - public ones re-exported
    cable_direction,
    cable_direction_accel,
    quaternion_from_euler,
    rotation_nwu_flu,
    wrap_pi,
)
from quadpayload.sim.plant.kinematics import rho as _rho
from quadpayload.sim.plant.kinematics import rho_accel as _rho_accel
from quadpayload.sim.plant.kinematics import rho_rate as _rho_rate
from quadpayload.sim.plant.kinematics import rotation as _rotation
from quadpayload.sim.plant.kinematics import to_body as _to_body
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    DALPHA,
    DBETA,
    DPHI,
    DPSI,
    DTHETA,
    DXP,
    DYP,
    DZP,
    PHI,
    PSI,
    Q_ALPHA,
    Q_BETA,
    Q_XP,
    Q_YP,
    Q_ZP,
    THETA,
    XP,
    YP,
    ZP,
    euler_ned_from_paper,
    flip3,
)
from quadpayload.sim.wire.dialect import mavlink as mav

#: Mean Earth radius PX4 uses for its local projection (CONSTANTS_RADIUS_OF_EARTH), m.
EARTH_RADIUS_M = 6371000.0
#: Earth's magnetic field near Zurich (PX4 SIH's default origin), NED, gauss.
MAG_NED_GAUSS = (0.21, 0.016, 0.43)


# --------------------------------------------------------------------------- kinematics
def local_to_geodetic(
    north_m: float, east_m: float, lat0_deg: float, lon0_deg: float
) -> tuple[float, float]:
    """PX4's azimuthal-equidistant projection (map_projection_reproject), degrees."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c == 0.0:
        return lat0_deg, lon0_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon)


# --------------------------------------------------------------------------- snapshot
class _once:
    """A value computed on first access and stored on the instance (read-only afterwards).

    What :func:`functools.cached_property` does from Python 3.12; 3.11's takes a lock on
    every first access, which cost more than the arithmetic it caches here. Being a
    non-data descriptor, the stored value shadows it, so later reads are plain attributes.
    """

    def __init__(self, func: Callable[[Any], Any]) -> None:
        self.func = func
        self.name = func.__name__
        self.__doc__ = func.__doc__

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.func(obj)
        return value


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the local frame (SIH_LOC_LAT0/LON0 in 1e-7 deg, SIH_LOC_H0 in m)."""

    lat_e7: int = 473977420
    lon_e7: int = 85455940
    alt_m: float = 489.4


@dataclass(frozen=True)
class VehicleStatus:
    """What the flight-controller logic reports alongside the physics (for status messages)."""

    armed: bool = True
    custom_mode: int = 0
    system_status: int = mav.MAV_STATE_ACTIVE
    landed_state: int = mav.MAV_LANDED_STATE_IN_AIR
    errors_comm: int = 0
    drop_rate_comm: int = 0
    load_permille: int = 0


@dataclass(frozen=True)
class Snapshot:
    """One physics instant, everything telemetry needs.

    Attributes
    ----------
    time_s
        Vehicle time since boot, s.
    x
        Plant state (16, paper order and frame).
    qdd
        Generalized accelerations (8) at this instant, from the plant model.
    u_px4
        Normalized rotor speeds (omega / omega_max) per PX4 motor.
    cable_length_m, payload_mass_kg, gravity_m_s2
        From the airframe (for the quad's position and the cable tension).
    ext_force_n
        External force on the payload, N, world NWU.
    unix_time_us
        Wall-clock UNIX time for SYSTEM_TIME (0 when unknown, e.g. in lockstep).
    status
        Flight-controller status.
    estimate
        What the estimator-like messages (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
        ODOMETRY, GLOBAL_POSITION_INT, HIGHRES_IMU) report: None for the exact state of this
        snapshot, an :class:`quadpayload.sim.vehicle.sensors.estimate.EstimateSample` (its own
        sample time), or :data:`NOT_YET` (no sample old enough yet: those messages wait).
    esc
        The newest ESC reading (:class:`quadpayload.sim.vehicle.sensors.esc.EscReading`) for
        ESC_STATUS, or None (not sent).
    """

    time_s: float
    x: np.ndarray
    qdd: np.ndarray
    u_px4: np.ndarray
    cable_length_m: float
    payload_mass_kg: float
    gravity_m_s2: float
    origin: Origin = field(default_factory=Origin)
    ext_force_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    unix_time_us: int = 0
    status: VehicleStatus = field(default_factory=VehicleStatus)
    estimate: Any = None
    esc: Any = None

    @property
    def time_usec(self) -> int:
        return int(round(self.time_s * 1e6))

    # Derived once per snapshot and shared by the messages built from it, in Python floats
    # (numpy's per-call overhead on 3-vectors costs more than the arithmetic).
    @_once
    def _xl(self) -> list[float]:
        return self.x.tolist()

    @_once
    def _ql(self) -> list[float]:
        return self.qdd.tolist()

    @_once
    def _rot(self) -> tuple[float, ...]:
        x = self._xl
        return _rotation(x[PHI], x[THETA], x[PSI])

    @_once
    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw), rad, MAVLink's convention (:func:`euler_ned`)."""
        return euler_ned(self._xl)

    @_once
    def rates_frd(self) -> tuple[float, float, float]:
        """Body rates (FRD), rad/s (:func:`body_rates_frd`)."""
        return _body_rates_frd(self._xl)

    @_once
    def quad_position_ned(self) -> tuple[float, float, float]:
        """The quad's position (NED), m."""
        return flip3(*_quad_position_nwu(self._xl, self.cable_length_m))

    @_once
    def quad_velocity_ned(self) -> tuple[float, float, float]:
        """The quad's velocity (NED), m/s."""
        return flip3(*_quad_velocity_nwu(self._xl, self.cable_length_m))

    def attach(self, estimate: Any, esc: Any) -> Snapshot:
        """Set :attr:`estimate` and :attr:`esc` (the runtime does it once, after the sensor
        models sampled this snapshot and before any message is built from it); returns self."""
        object.__setattr__(self, "estimate", estimate)
        object.__setattr__(self, "esc", esc)
        return self

    @_once
    def specific_force_frd(self) -> tuple[float, float, float]:
        """What an exact accelerometer reads (FRD), m/s^2 (:func:`specific_force_frd`)."""
        return _specific_force_frd(self)

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1e3) & 0xFFFFFFFF


#: :attr:`Snapshot.estimate` when the estimate model has no sample old enough yet.
NOT_YET = object()


def _reported(s: Snapshot) -> Any:
    """The source of the estimator-like messages: the estimate sample, the snapshot itself
    (exact), or None (nothing to send yet). Both carry ``time_usec``, ``time_boot_ms``,
    ``euler``, ``rates_frd``, ``quad_position_ned``, ``quad_velocity_ned`` and ``_rot``."""
    e = s.estimate
    if e is None:
        return s
    return None if e is NOT_YET else e


# --------------------------------------------------------------------------- derived
def _quad_position_nwu(x: Sequence[float], cable_length_m: float) -> tuple[float, float, float]:
    r0, r1, r2 = _rho(x[ALPHA], x[BETA])
    L = cable_length_m
    return x[XP] + L * r0, x[YP] + L * r1, x[ZP] + L * r2


def _quad_velocity_nwu(x: Sequence[float], cable_length_m: float) -> tuple[float, float, float]:
    d0, d1, d2 = _rho_rate(x[ALPHA], x[BETA], x[DALPHA], x[DBETA])
    L = cable_length_m
    return x[DXP] + L * d0, x[DYP] + L * d1, x[DZP] + L * d2


def quad_position_nwu(x: np.ndarray, cable_length_m: float) -> np.ndarray:
    """xi_Q = xi_P + Lr rho, m (NWU)."""
    return np.array(_quad_position_nwu(x, cable_length_m))


def quad_velocity_nwu(x: np.ndarray, cable_length_m: float) -> np.ndarray:
    return np.array(_quad_velocity_nwu(x, cable_length_m))


def _body_rates_frd(x: Sequence[float]) -> tuple[float, float, float]:
    sf, cf = math.sin(x[PHI]), math.cos(x[PHI])
    st, ct = math.sin(x[THETA]), math.cos(x[THETA])
    dphi, dtheta, dpsi = float(x[DPHI]), float(x[DTHETA]), float(x[DPSI])
    # W(phi, theta) [phi', theta', psi'] in FLU, then the flip to FRD.
    return flip3(dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi)


def body_rates_frd(x: np.ndarray) -> np.ndarray:
    """Body angular rates (FRD), rad/s: P W(phi, theta) [phi', theta', psi']."""
    return np.array(_body_rates_frd(x))


def euler_ned(x: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in MAVLink's convention, yaw wrapped to [-pi, pi)."""
    roll, pitch, yaw = euler_ned_from_paper(float(x[PHI]), float(x[THETA]), float(x[PSI]))
    return roll, pitch, wrap_pi(yaw)


def _quad_acceleration_nwu(s: Snapshot) -> tuple[float, float, float]:
    x, q, lr = s._xl, s._ql, s.cable_length_m
    r0, r1, r2 = _rho_accel(x[ALPHA], x[BETA], x[DALPHA], x[DBETA], q[Q_ALPHA], q[Q_BETA])
    return q[Q_XP] + lr * r0, q[Q_YP] + lr * r1, q[Q_ZP] + lr * r2


def _specific_force_frd(s: Snapshot) -> tuple[float, float, float]:
    a0, a1, a2 = _quad_acceleration_nwu(s)
    return flip3(*_to_body(s._rot, (a0, a1, a2 + s.gravity_m_s2)))


def quad_acceleration_nwu(s: Snapshot) -> np.ndarray:
    """Quad acceleration (NWU), m/s^2: payload acceleration + Lr rho''."""
    return np.array(_quad_acceleration_nwu(s))


def specific_force_frd(s: Snapshot) -> np.ndarray:
    """What an accelerometer on the quad reads (FRD), m/s^2; (0, 0, -g) in hover."""
    return np.array(_specific_force_frd(s))


def cable_tension_n(s: Snapshot) -> float:
    """Cable force on the payload along rho, N (negative would mean the cable pushes)."""
    x, q, m = s._xl, s._ql, s.payload_mass_kg
    f0, f1, f2 = s.ext_force_n.tolist()
    r0, r1, r2 = _rho(x[ALPHA], x[BETA])
    g = s.gravity_m_s2
    return r0 * (m * q[Q_XP] - f0) + r1 * (m * q[Q_YP] - f1) + r2 * (m * (q[Q_ZP] + g) - f2)


# --------------------------------------------------------------------------- messages
def heartbeat(s: Snapshot) -> mav.MAVLink_message:
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if s.status.armed:
        base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_AUTOPILOT_PX4,
        base,
        s.status.custom_mode,
        s.status.system_status,
        3,
    )


def attitude(s: Snapshot) -> mav.MAVLink_message | None:
    e = _reported(s)
    if e is None:
        return None
    return mav.MAVLink_attitude_message(e.time_boot_ms, *e.euler, *e.rates_frd)


def attitude_quaternion(s: Snapshot) -> mav.MAVLink_message | None:
    e = _reported(s)
    if e is None:
        return None
    w, qx, qy, qz = quaternion_from_euler(*e.euler)
    return mav.MAVLink_attitude_quaternion_message(
        e.time_boot_ms, w, qx, qy, qz, *e.rates_frd, [0.0, 0.0, 0.0, 0.0]
    )


def local_position_ned(s: Snapshot) -> mav.MAVLink_message | None:
    e = _reported(s)
    if e is None:
        return None
    return mav.MAVLink_local_position_ned_message(
        e.time_boot_ms, *e.quad_position_ned, *e.quad_velocity_ned
    )


#: Upper-right-triangle indices (row-major, 6x6) of the diagonal of ODOMETRY's covariances.
_COV_DIAGONAL = (0, 6, 11, 15, 18, 20)


def odometry(s: Snapshot) -> mav.MAVLink_message | None:
    """ODOMETRY as PX4 >= 1.14 sends EKF2's vehicle_odometry (mavlink ODOMETRY stream): pose in
    LOCAL_NED, velocity in LOCAL_NED (EKF2 publishes VELOCITY_FRAME_NED), estimator type
    AUTOPILOT, covariances NaN but their diagonals (position, attitude; velocity)."""
    e = _reported(s)
    if e is None:
        return None
    pose_cov = [math.nan] * 21
    vel_cov = [math.nan] * 21
    pv, vv, av = (
        (0.0, 0.0, 0.0)
        if e is s
        else (e.position_var_m2, e.velocity_var_m2_s2, e.attitude_var_rad2)
    )
    for i, v in zip(_COV_DIAGONAL, (pv, pv, pv, av, av, av), strict=True):
        pose_cov[i] = v
    for i in _COV_DIAGONAL[:3]:
        vel_cov[i] = vv
    return mav.MAVLink_odometry_message(
        e.time_usec,
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_LOCAL_NED,
        *e.quad_position_ned,
        list(quaternion_from_euler(*e.euler)),
        *e.quad_velocity_ned,
        *e.rates_frd,
        pose_cov,
        vel_cov,
        0,
        mav.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        100,
    )


def global_position_int(s: Snapshot) -> mav.MAVLink_message | None:
    e = _reported(s)
    if e is None:
        return None
    pos, vel = e.quad_position_ned, e.quad_velocity_ned
    lat, lon = local_to_geodetic(pos[0], pos[1], s.origin.lat_e7 * 1e-7, s.origin.lon_e7 * 1e-7)
    hdg = int(round(math.degrees(e.euler[2]) % 360.0 * 100)) % 36000
    return mav.MAVLink_global_position_int_message(
        e.time_boot_ms,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round((s.origin.alt_m - pos[2]) * 1e3)),
        int(round(-pos[2] * 1e3)),
        *(_clamp_int16(v * 100.0) for v in vel),
        hdg,
    )


def home_position(s: Snapshot) -> mav.MAVLink_message:
    """Home at the local origin (where PX4 SIH starts), 0 m above it."""
    return mav.MAVLink_home_position_message(
        s.origin.lat_e7,
        s.origin.lon_e7,
        int(round(s.origin.alt_m * 1e3)),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        s.time_usec,
    )


def highres_imu(s: Snapshot) -> mav.MAVLink_message | None:
    e = _reported(s)
    if e is None:
        return None
    if e is s:
        acc, gyro = s.specific_force_frd, s.rates_frd
    else:
        acc, gyro = e.imu_accel_frd, e.imu_gyro_frd
    # Earth's field near Zurich (NED, gauss) rotated into the body (FRD).
    mag = flip3(*_to_body(e._rot, flip3(*MAG_NED_GAUSS)))
    alt = s.origin.alt_m - e.quad_position_ned[2]
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    return mav.MAVLink_highres_imu_message(
        e.time_usec,
        *acc,
        *gyro,
        *mag,
        pressure_hpa,
        0.0,
        alt,
        25.0,
        0x1FFF,
        0,
    )


def payload_state(s: Snapshot) -> mav.MAVLink_message:
    """The dialect's PAYLOAD_STATE (payload position/velocity NED, cable angles, tension)."""
    x = s._xl
    tension = cable_tension_n(s)
    return mav.MAVLink_payload_state_message(
        s.time_usec,
        *flip3(x[XP], x[YP], x[ZP]),
        *flip3(x[DXP], x[DYP], x[DZP]),
        x[ALPHA],
        x[BETA],
        x[DALPHA],
        x[DBETA],
        abs(tension),
        1 if tension > 0.0 else 0,
    )


_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
)


def sys_status(s: Snapshot) -> mav.MAVLink_message:
    """SYS_STATUS; errors_comm counts the dropped (malformed, bad-CRC, unknown) packets."""
    return mav.MAVLink_sys_status_message(
        _SENSORS,
        _SENSORS,
        _SENSORS,
        s.status.load_permille,
        16200,
        -1,
        -1,
        min(s.status.drop_rate_comm, 10000),
        min(s.status.errors_comm, 0xFFFF),
        0,
        0,
        0,
        0,
    )


def extended_sys_state(s: Snapshot) -> mav.MAVLink_message:
    return mav.MAVLink_extended_sys_state_message(
        mav.MAV_VTOL_STATE_UNDEFINED, s.status.landed_state
    )


def system_time(s: Snapshot) -> mav.MAVLink_message:
    return mav.MAVLink_system_time_message(s.unix_time_us, s.time_boot_ms)


def actuator_output_status(s: Snapshot) -> mav.MAVLink_message:
    """Normalized rotor speeds (omega / QP_OMEGA_MAX) per PX4 motor in actuator[0..3]."""
    outputs = [0.0] * 32
    outputs[: len(s.u_px4)] = [float(u) for u in s.u_px4]
    return mav.MAVLink_actuator_output_status_message(s.time_usec, (1 << len(s.u_px4)) - 1, outputs)


def esc_status(s: Snapshot) -> mav.MAVLink_message | None:
    """ESC_STATUS (291): the ESCs' measured speed per PX4 motor (rpm), at the reading's sample
    time; voltage and current are not simulated (0)."""
    r = s.esc
    if r is None:
        return None
    rpm = (list(r.rpm) + [0, 0, 0, 0])[:4]
    return mav.MAVLink_esc_status_message(0, r.time_usec, rpm, [0.0] * 4, [0.0] * 4)


def cable_sensor(reading: Any, sensor_id: int = 0) -> mav.MAVLink_message:
    """CABLE_SENSOR from a :class:`quadpayload.sim.vehicle.sensors.cable_encoder.CableReading`."""
    return mav.MAVLink_cable_sensor_message(
        reading.time_usec,
        reading.angle_x_rad,
        reading.angle_y_rad,
        reading.count_x,
        reading.count_y,
        reading.counts_per_rev,
        sensor_id,
        1 if reading.valid else 0,
    )


def _clamp_int16(value: float) -> int:
    return max(-32768, min(32767, int(round(value))))


#: Message name -> builder, in the order a batch is sent (PAYLOAD_STATE last: it closes a
#: lockstep step's telemetry).
BUILDERS = {
    "HEARTBEAT": heartbeat,
    "SYS_STATUS": sys_status,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "SYSTEM_TIME": system_time,
    "HOME_POSITION": home_position,
    "HIGHRES_IMU": highres_imu,
    "ATTITUDE": attitude,
    "ATTITUDE_QUATERNION": attitude_quaternion,
    "LOCAL_POSITION_NED": local_position_ned,
    "ODOMETRY": odometry,
    "GLOBAL_POSITION_INT": global_position_int,
    "ACTUATOR_OUTPUT_STATUS": actuator_output_status,
    "ESC_STATUS": esc_status,
    "PAYLOAD_STATE": payload_state,
}

#: Message name -> MAVLink id, for SET_MESSAGE_INTERVAL / REQUEST_MESSAGE.
STREAM_IDS: dict[str, int] = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in BUILDERS}
STREAM_NAMES: dict[int, str] = {v: k for k, v in STREAM_IDS.items()}
