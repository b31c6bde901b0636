"""The vehicle's uXRCE-DDS telemetry: px4_msgs samples built from one physics snapshot.

What PX4's estimator and drivers publish under ``/fmu/out``, built from the same
:class:`Snapshot` as the MAVLink streams, with the same sensor models (so both transports
show one vehicle): odometry (pose NED, velocity NED, body rates FRD), attitude and local
position carry the estimate model's sample (noise, bias, latency; its variances), as
ATTITUDE / LOCAL_POSITION_NED / ODOMETRY do; SensorCombined the IMU model's reading (specific
force and rates, FRD); EscStatus the ESC model's measured rpm (PX4 motor order); and the
commander's VehicleStatus. At ideal realism the models are exact and the samples are the
snapshot's.

Timestamps, as PX4 writes them: ``timestamp`` is when the message is published,
``timestamp_sample`` when the data was sampled (the estimate's sample time, older by the
model's latency); SensorCombined's ``timestamp`` is its gyro sample. Both are PX4's boot time
in microseconds plus ``offset_us``: the time offset PX4's uxrce_dds_client adds to every
``timestamp`` and ``timestamp_sample`` field it serializes (its session's time sync with the
agent, UXRCE_DDS_SYNCT; 0 without sync). Nested ones (EscReport) are left as they are, as
PX4's serializer leaves them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.wire import dds as px4

#: PX4's uxrce_dds_client rate limits (dds_topics.yaml), Hz; SensorCombined and EscStatus are
#: unlimited there (they follow the driver), taken here at the client's 100 Hz poll. Written
#: in this order: the odometry, which a lockstep bridge steps on, closes a step's samples.
RATES_HZ: dict[str, float] = {
    "vehicle_local_position": 50.0,
    "vehicle_attitude": 50.0,
    "sensor_combined": 100.0,
    "esc_status": 50.0,
    "vehicle_odometry": 100.0,
    "vehicle_status": 5.0,
}

#: MAV_TYPE_QUADROTOR
_MAV_TYPE_QUADROTOR = 2
_RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


def reported(s: tm.Snapshot) -> Any:
    """What the estimator-like topics carry: the estimate model's sample, the snapshot
    itself (exact models), or None (no sample old enough yet: nothing is published)."""
    e = s.estimate
    if e is None:
        return s
    return None if e is tm.NOT_YET else e


def _variances(s: tm.Snapshot, e: Any) -> tuple[float, float, float]:
    """(position m^2, velocity m^2/s^2, attitude rad^2) the estimate reports; 0 when exact."""
    if e is s:
        return 0.0, 0.0, 0.0
    return e.position_var_m2, e.velocity_var_m2_s2, e.attitude_var_rad2


def vehicle_odometry(s: tm.Snapshot, offset_us: int = 0) -> px4.VehicleOdometry | None:
    """VehicleOdometry as EKF2 publishes it: position and velocity NED, quaternion body FRD
    -> NED, rates FRD, the diagonal variances; None before the first estimate sample."""
    e = reported(s)
    if e is None:
        return None
    pv, vv, av = _variances(s, e)
    return px4.VehicleOdometry(
        timestamp=s.time_usec + offset_us,
        timestamp_sample=e.time_usec + offset_us,
        pose_frame=px4.VehicleOdometry.POSE_FRAME_NED,
        position=list(e.quad_position_ned),
        q=list(tm.quaternion_from_euler(*e.euler)),
        velocity_frame=px4.VehicleOdometry.VELOCITY_FRAME_NED,
        velocity=list(e.quad_velocity_ned),
        angular_velocity=list(e.rates_frd),
        position_variance=[pv] * 3,
        orientation_variance=[av] * 3,
        velocity_variance=[vv] * 3,
        reset_counter=0,
        quality=100,
    )


def vehicle_attitude(s: tm.Snapshot, offset_us: int = 0) -> px4.VehicleAttitude | None:
    """VehicleAttitude: Hamilton quaternion (w, x, y, z), body FRD -> NED."""
    e = reported(s)
    if e is None:
        return None
    return px4.VehicleAttitude(
        timestamp=s.time_usec + offset_us,
        timestamp_sample=e.time_usec + offset_us,
        q=list(tm.quaternion_from_euler(*e.euler)),
        delta_q_reset=[0.0, 0.0, 0.0, 0.0],
        quat_reset_counter=0,
    )


def _acceleration_ned(s: tm.Snapshot, e: Any) -> tuple[float, float, float]:
    """The quad's acceleration (NED): exact, or the IMU reading rotated into NED plus gravity
    (what EKF2 reports: its corrected specific force in the world frame)."""
    if e is s:
        a0, a1, a2 = tm.quad_acceleration_nwu(s)
        return a0, -a1, -a2
    r = e._rot  # FLU -> NWU of the estimated attitude
    f = np.asarray(e.imu_accel_frd, dtype=float) * (1.0, -1.0, -1.0)  # FLU
    a = np.asarray(r, dtype=float).reshape(3, 3) @ f - (0.0, 0.0, s.gravity_m_s2)
    return float(a[0]), float(-a[1]), float(-a[2])


def vehicle_local_position(s: tm.Snapshot, release: str, offset_us: int = 0) -> object | None:
    """VehicleLocalPosition (the quad's, NED) in the layout of PX4 ``release``, with the
    estimate's standard deviations (eph, epv, evh, evv)."""
    e = reported(s)
    if e is None:
        return None
    n, east, d = e.quad_position_ned
    vn, ve, vd = e.quad_velocity_ned
    ax, ay, az = _acceleration_ned(s, e)
    pv, vv, _ = _variances(s, e)
    cls = px4.topic_type("vehicle_local_position", release)
    return cls(
        timestamp=s.time_usec + offset_us,
        timestamp_sample=e.time_usec + offset_us,
        xy_valid=True,
        z_valid=True,
        v_xy_valid=True,
        v_z_valid=True,
        x=n,
        y=east,
        z=d,
        vx=vn,
        vy=ve,
        vz=vd,
        z_deriv=vd,
        ax=ax,
        ay=ay,
        az=az,
        heading=e.euler[2],
        heading_good_for_control=True,
        xy_global=True,
        z_global=True,
        ref_lat=s.origin.lat_e7 * 1e-7,
        ref_lon=s.origin.lon_e7 * 1e-7,
        ref_alt=s.origin.alt_m,
        dist_bottom=-d,
        dist_bottom_valid=True,
        eph=math.sqrt(2.0 * pv),
        epv=math.sqrt(pv),
        evh=math.sqrt(2.0 * vv),
        evv=math.sqrt(vv),
    )


def sensor_combined(
    s: tm.Snapshot, period_us: int = 10_000, offset_us: int = 0
) -> px4.SensorCombined | None:
    """SensorCombined: gyro (rad/s) and accelerometer (specific force, m/s^2), body FRD, the
    IMU model's reading (noise, bias) as HIGHRES_IMU sends it; ``timestamp`` is its sample
    time (PX4: the gyro's). None before the first sample."""
    e = reported(s)
    if e is None:
        return None
    if e is s:  # exact models (ideal realism)
        acc, gyro = tm.specific_force_frd(s), s.rates_frd
    else:
        acc, gyro = e.imu_accel_frd, e.imu_gyro_frd
    return px4.SensorCombined(
        timestamp=e.time_usec + offset_us,
        gyro_rad=[float(v) for v in gyro],
        gyro_integral_dt=period_us,
        accelerometer_timestamp_relative=0,
        accelerometer_m_s2=[float(v) for v in acc],
        accelerometer_integral_dt=period_us,
    )


def esc_status(
    s: tm.Snapshot, omega_max_rad_s: float, armed: bool, offset_us: int = 0
) -> px4.EscStatus | None:
    """EscStatus: the ESC model's newest reading (measured rpm per PX4 motor, ESC i = motor
    i + 1, its sample time), 4 ESCs online; None without ESC telemetry (exact models at ideal
    realism: no ESC_STATUS on MAVLink either), as a PX4 without it publishes none."""
    if s.esc is None:
        return None
    rpm, t_us = [int(v) for v in s.esc.rpm][:4], s.esc.time_usec
    reports = [px4.EscReport() for _ in range(8)]
    for i, r in enumerate(rpm):
        u = r / (omega_max_rad_s * _RAD_S_TO_RPM)
        reports[i] = px4.EscReport(
            timestamp=t_us,  # nested: PX4's serializer adds no offset here
            esc_rpm=r,
            esc_address=i + 1,
            actuator_function=px4.ActuatorMotors.ACTUATOR_FUNCTION_MOTOR1 + i,
            esc_power=int(round(100 * min(max(u, 0.0), 1.0))),
        )
    return px4.EscStatus(
        timestamp=t_us + offset_us,
        counter=(t_us // 1000) & 0xFFFF,
        esc_count=4,
        esc_connectiontype=px4.EscStatus.ESC_CONNECTION_TYPE_DSHOT,
        esc_online_flags=0x0F,
        esc_armed_flags=0x0F if armed else 0,
        esc=reports,
    )


@dataclass(frozen=True)
class CommanderState:
    """What VehicleStatus reports of the flight controller (vehicle time, us)."""

    armed: bool
    nav_state: int
    failsafe: bool
    nav_state_timestamp_us: int
    armed_time_us: int
    system_id: int
    component_id: int


def vehicle_status(now_us: int, c: CommanderState, release: str, offset_us: int = 0) -> object:
    """VehicleStatus in the layout of PX4 ``release`` (``timestamp`` + ``offset_us``; the other
    times are PX4's boot time, as PX4 sends them)."""
    cls = px4.topic_type("vehicle_status", release)
    return cls(
        timestamp=now_us + offset_us,
        armed_time=c.armed_time_us if c.armed else 0,
        arming_state=cls.ARMING_STATE_ARMED if c.armed else cls.ARMING_STATE_DISARMED,
        nav_state_timestamp=c.nav_state_timestamp_us,
        nav_state_user_intention=c.nav_state,
        nav_state=c.nav_state,
        vehicle_type=cls.VEHICLE_TYPE_ROTARY_WING,
        failsafe=c.failsafe,
        system_type=_MAV_TYPE_QUADROTOR,
        system_id=c.system_id,
        component_id=c.component_id,
        power_input_valid=True,
        pre_flight_checks_pass=True,
    )
