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
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .dialect import mavlink as mav

#: Mean Earth radius PX4 uses for its local projection (CONSTANTS_RADIUS_OF_EARTH), m.
EARTH_RADIUS_M = 6371000.0
#: Flip between the paper frame (NWU / FLU) and MAVLink's (NED / FRD).
P_FLIP = np.array([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- kinematics
def cable_direction(alpha: float, beta: float) -> np.ndarray:
    """rho (NWU), the unit vector from the payload to the attachment point."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    return np.array([-sb, -ca * cb, sa * cb])


def cable_direction_rate(alpha: float, beta: float, da: float, db: float) -> np.ndarray:
    """d(rho)/dt (NWU), 1/s."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    return np.array([-cb * db, sa * cb * da + ca * sb * db, ca * cb * da - sa * sb * db])


def cable_direction_accel(
    alpha: float, beta: float, da: float, db: float, dda: float, ddb: float
) -> np.ndarray:
    """d^2(rho)/dt^2 (NWU), 1/s^2."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    s2 = da * da + db * db
    return np.array(
        [
            sb * db * db - cb * ddb,
            ca * cb * s2 - 2.0 * sa * sb * da * db + sa * cb * dda + ca * sb * ddb,
            -sa * cb * s2 - 2.0 * ca * sb * da * db + ca * cb * dda - sa * sb * ddb,
        ]
    )


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """W(phi, theta) of the paper's eq. (1): body rates (FLU) = W [phi', theta', psi']."""
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def rotation_nwu_flu(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body FLU -> world NWU."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """(w, x, y, z) of the Z-Y-X Euler angles (MAVLink convention, Hamilton)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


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
    imu_noise
        Optional additive noise [accel (3, m/s^2), gyro (3, rad/s)] on HIGHRES_IMU.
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
    imu_noise: np.ndarray | None = None

    @property
    def time_usec(self) -> int:
        return int(round(self.time_s * 1e6))

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1e3) & 0xFFFFFFFF


# --------------------------------------------------------------------------- derived
def payload_position_nwu(x: np.ndarray) -> np.ndarray:
    return np.array([x[0], x[2], x[4]])


def payload_velocity_nwu(x: np.ndarray) -> np.ndarray:
    return np.array([x[1], x[3], x[5]])


def quad_position_nwu(x: np.ndarray, cable_length_m: float) -> np.ndarray:
    """xi_Q = xi_P + Lr rho, m (NWU)."""
    return payload_position_nwu(x) + cable_length_m * cable_direction(x[6], x[8])


def quad_velocity_nwu(x: np.ndarray, cable_length_m: float) -> np.ndarray:
    return payload_velocity_nwu(x) + cable_length_m * cable_direction_rate(x[6], x[8], x[7], x[9])


def body_rates_frd(x: np.ndarray) -> np.ndarray:
    """Body angular rates (FRD), rad/s: P W(phi, theta) [phi', theta', psi']."""
    omega_flu = euler_rate_matrix(x[10], x[12]) @ np.array([x[11], x[13], x[15]])
    return P_FLIP * omega_flu


def euler_ned(x: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in MAVLink's convention, yaw wrapped to [-pi, pi)."""
    return float(x[10]), float(-x[12]), wrap_pi(float(-x[14]))


def quad_acceleration_nwu(s: Snapshot) -> np.ndarray:
    """Quad acceleration (NWU), m/s^2: payload acceleration + Lr rho''."""
    x, q = s.x, s.qdd
    a_p = np.array([q[0], q[1], q[2]])
    return a_p + s.cable_length_m * cable_direction_accel(x[6], x[8], x[7], x[9], q[3], q[4])


def specific_force_frd(s: Snapshot) -> np.ndarray:
    """What an accelerometer on the quad reads (FRD), m/s^2; (0, 0, -g) in hover."""
    f_nwu = quad_acceleration_nwu(s) + np.array([0.0, 0.0, s.gravity_m_s2])
    f_flu = rotation_nwu_flu(s.x[10], s.x[12], s.x[14]).T @ f_nwu
    return P_FLIP * f_flu


def cable_tension_n(s: Snapshot) -> float:
    """Cable force on the payload along rho, N (negative would mean the cable pushes)."""
    x, q = s.x, s.qdd
    a_p = np.array([q[0], q[1], q[2]])
    force = s.payload_mass_kg * (a_p + np.array([0.0, 0.0, s.gravity_m_s2])) - s.ext_force_n
    return float(cable_direction(x[6], x[8]) @ force)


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


def attitude(s: Snapshot) -> mav.MAVLink_message:
    roll, pitch, yaw = euler_ned(s.x)
    p, q, r = body_rates_frd(s.x)
    return mav.MAVLink_attitude_message(s.time_boot_ms, roll, pitch, yaw, p, q, r)


def attitude_quaternion(s: Snapshot) -> mav.MAVLink_message:
    w, qx, qy, qz = quaternion_from_euler(*euler_ned(s.x))
    p, q, r = body_rates_frd(s.x)
    return mav.MAVLink_attitude_quaternion_message(
        s.time_boot_ms, w, qx, qy, qz, p, q, r, [0.0, 0.0, 0.0, 0.0]
    )


def local_position_ned(s: Snapshot) -> mav.MAVLink_message:
    pos = P_FLIP * quad_position_nwu(s.x, s.cable_length_m)
    vel = P_FLIP * quad_velocity_nwu(s.x, s.cable_length_m)
    return mav.MAVLink_local_position_ned_message(s.time_boot_ms, *pos, *vel)


def odometry(s: Snapshot) -> mav.MAVLink_message:
    """ODOMETRY as PX4 sends it: pose in LOCAL_NED, velocity in BODY_FRD."""
    pos = P_FLIP * quad_position_nwu(s.x, s.cable_length_m)
    roll, pitch, yaw = euler_ned(s.x)
    quat = quaternion_from_euler(roll, pitch, yaw)
    v_flu = rotation_nwu_flu(s.x[10], s.x[12], s.x[14]).T @ quad_velocity_nwu(s.x, s.cable_length_m)
    v_frd = P_FLIP * v_flu
    rates = body_rates_frd(s.x)
    nan21 = [math.nan] * 21
    return mav.MAVLink_odometry_message(
        s.time_usec,
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_BODY_FRD,
        *pos,
        list(quat),
        *v_frd,
        *rates,
        nan21,
        nan21,
        0,
        mav.MAV_ESTIMATOR_TYPE_NAIVE,
        100,
    )


def global_position_int(s: Snapshot) -> mav.MAVLink_message:
    pos = P_FLIP * quad_position_nwu(s.x, s.cable_length_m)
    vel = P_FLIP * quad_velocity_nwu(s.x, s.cable_length_m)
    lat, lon = local_to_geodetic(pos[0], pos[1], s.origin.lat_e7 * 1e-7, s.origin.lon_e7 * 1e-7)
    _, _, yaw = euler_ned(s.x)
    hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
    return mav.MAVLink_global_position_int_message(
        s.time_boot_ms,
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


def highres_imu(s: Snapshot) -> mav.MAVLink_message:
    acc = specific_force_frd(s)
    gyro = body_rates_frd(s.x)
    if s.imu_noise is not None:
        acc = acc + s.imu_noise[:3]
        gyro = gyro + s.imu_noise[3:6]
    # Earth's field near Zurich (NED, gauss) rotated into the body.
    mag_ned = np.array([0.21, 0.016, 0.43])
    r_ned_frd = P_FLIP[:, None] * rotation_nwu_flu(s.x[10], s.x[12], s.x[14]) * P_FLIP[None, :]
    mag = r_ned_frd.T @ mag_ned
    alt = s.origin.alt_m + quad_position_nwu(s.x, s.cable_length_m)[2]
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    return mav.MAVLink_highres_imu_message(
        s.time_usec,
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
    x = s.x
    pos = P_FLIP * payload_position_nwu(x)
    vel = P_FLIP * payload_velocity_nwu(x)
    tension = cable_tension_n(s)
    return mav.MAVLink_payload_state_message(
        s.time_usec,
        *pos,
        *vel,
        x[6],
        x[8],
        x[7],
        x[9],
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
    "PAYLOAD_STATE": payload_state,
}

#: Message name -> MAVLink id, for SET_MESSAGE_INTERVAL / REQUEST_MESSAGE.
STREAM_IDS: dict[str, int] = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in BUILDERS}
STREAM_NAMES: dict[int, str] = {v: k for k, v in STREAM_IDS.items()}

#: PX4's onboard-mode default rates, Hz (the companion link).
ONBOARD_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "SYSTEM_TIME": 1.0,
    "HOME_POSITION": 0.5,
    "HIGHRES_IMU": 50.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "ACTUATOR_OUTPUT_STATUS": 10.0,
    "PAYLOAD_STATE": 50.0,
}

#: PX4's normal-mode (ground station) default rates, Hz; 0 = not streamed.
NORMAL_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "SYSTEM_TIME": 1.0,
    "HOME_POSITION": 0.5,
    "HIGHRES_IMU": 0.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 0.0,
    "LOCAL_POSITION_NED": 1.0,
    "ODOMETRY": 0.0,
    "GLOBAL_POSITION_INT": 5.0,
    "ACTUATOR_OUTPUT_STATUS": 1.0,
    "PAYLOAD_STATE": 5.0,
}

RATE_TABLES: dict[str, Mapping[str, float]] = {
    "onboard": ONBOARD_RATES_HZ,
    "normal": NORMAL_RATES_HZ,
}


class StreamSchedule:
    """Which streams are due at a vehicle time, per link (PX4 keeps rates per link).

    Intervals are in seconds of vehicle time; an interval of 0 means "every tick"; ``None``
    means off. Due times advance by whole intervals, so the long-run rate is exact even when
    the tick period does not divide the interval.

    Parameters
    ----------
    defaults_hz
        Default rate of each stream, Hz (0 = off).
    every_tick
        Streams sent at every tick by default (lockstep's per-step state).
    """

    def __init__(self, defaults_hz: Mapping[str, float], every_tick: Iterable[str] = ()) -> None:
        self._defaults: dict[str, float | None] = {}
        for name in BUILDERS:
            hz = defaults_hz.get(name, 0.0)
            self._defaults[name] = (1.0 / hz) if hz > 0 else None
        for name in every_tick:
            self._defaults[name] = 0.0
        self.interval_s: dict[str, float | None] = dict(self._defaults)
        self._next_s: dict[str, float] = {name: 0.0 for name in BUILDERS}
        self._earliest_s = 0.0

    def set_interval(self, name: str, interval_s: float | None, now_s: float) -> None:
        """Set a stream's interval (None = off); the next sample goes out at once."""
        self.interval_s[name] = interval_s
        self._next_s[name] = now_s
        self._earliest_s = min(self._earliest_s, now_s)

    def reset(self, name: str, now_s: float) -> None:
        """Back to the default interval."""
        self.set_interval(name, self._defaults[name], now_s)

    def interval_us(self, name: str) -> int:
        """MESSAGE_INTERVAL's encoding: -1 off, else microseconds."""
        iv = self.interval_s[name]
        return -1 if iv is None else int(round(iv * 1e6))

    def due(self, now_s: float, eps_s: float = 1e-9) -> list[str]:
        """Streams due at ``now_s`` (in batch order); advances their next due time."""
        if now_s + eps_s < self._earliest_s:
            return []  # the common case at 1 kHz: nothing due this tick
        out = []
        for name, iv in self.interval_s.items():
            if iv is None:
                continue
            nxt = self._next_s[name]
            if now_s + eps_s >= nxt:
                out.append(name)
                nxt += iv
                # After a pause (or an interval change) do not send a burst to catch up.
                self._next_s[name] = nxt if nxt > now_s + eps_s - iv else now_s + iv
        active = [t for n, t in self._next_s.items() if self.interval_s[n] is not None]
        self._earliest_s = min(active) if active else math.inf
        return out
