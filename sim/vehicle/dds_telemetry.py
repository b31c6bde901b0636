"""The vehicle's uXRCE-DDS telemetry: px4_msgs samples built from one physics snapshot.

What PX4's estimator and drivers publish under ``/fmu/out``, built from the same
:class:`Snapshot` as the MAVLink streams (so both transports show one vehicle): odometry
(pose NED, velocity NED, body rates FRD), attitude, local position, the IMU
(SensorCombined: specific force and rates, FRD), ESC rpm in PX4 motor order, and the
commander's VehicleStatus. Timestamps are the vehicle's boot time in microseconds; the
sample time is the snapshot's (PX4's ``timestamp_sample``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.wire import dds as px4

#: PX4's uxrce_dds_client rate limits (dds_topics.yaml), Hz; SensorCombined and EscStatus are
#: unlimited there (they follow the driver), taken here at the client's 100 Hz poll.
RATES_HZ: dict[str, float] = {
    "vehicle_odometry": 100.0,
    "vehicle_local_position": 50.0,
    "vehicle_attitude": 50.0,
    "sensor_combined": 100.0,
    "esc_status": 50.0,
    "vehicle_status": 5.0,
}

#: MAV_TYPE_QUADROTOR
_MAV_TYPE_QUADROTOR = 2
_RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


def vehicle_odometry(s: tm.Snapshot) -> px4.VehicleOdometry:
    """VehicleOdometry: position and velocity NED, quaternion body FRD -> NED, rates FRD."""
    q = tm.quaternion_from_euler(*s.euler)
    return px4.VehicleOdometry(
        timestamp=s.time_usec,
        timestamp_sample=s.time_usec,
        pose_frame=px4.VehicleOdometry.POSE_FRAME_NED,
        position=list(s.quad_position_ned),
        q=list(q),
        velocity_frame=px4.VehicleOdometry.VELOCITY_FRAME_NED,
        velocity=list(s.quad_velocity_ned),
        angular_velocity=list(s.rates_frd),
        position_variance=[0.0, 0.0, 0.0],
        orientation_variance=[0.0, 0.0, 0.0],
        velocity_variance=[0.0, 0.0, 0.0],
        reset_counter=0,
        quality=100,
    )


def vehicle_attitude(s: tm.Snapshot) -> px4.VehicleAttitude:
    """VehicleAttitude: Hamilton quaternion (w, x, y, z), body FRD -> NED."""
    return px4.VehicleAttitude(
        timestamp=s.time_usec,
        timestamp_sample=s.time_usec,
        q=list(tm.quaternion_from_euler(*s.euler)),
        delta_q_reset=[0.0, 0.0, 0.0, 0.0],
        quat_reset_counter=0,
    )


def vehicle_local_position(s: tm.Snapshot, release: str) -> object:
    """VehicleLocalPosition (the quad's, NED) in the layout of PX4 ``release``."""
    n, e, d = s.quad_position_ned
    vn, ve, vd = s.quad_velocity_ned
    a0, a1, a2 = tm.quad_acceleration_nwu(s)
    cls = px4.topic_type("vehicle_local_position", release)
    return cls(
        timestamp=s.time_usec,
        timestamp_sample=s.time_usec,
        xy_valid=True,
        z_valid=True,
        v_xy_valid=True,
        v_z_valid=True,
        x=n,
        y=e,
        z=d,
        vx=vn,
        vy=ve,
        vz=vd,
        z_deriv=vd,
        ax=a0,
        ay=-a1,
        az=-a2,
        heading=s.euler[2],
        heading_good_for_control=True,
        xy_global=True,
        z_global=True,
        ref_lat=s.origin.lat_e7 * 1e-7,
        ref_lon=s.origin.lon_e7 * 1e-7,
        ref_alt=s.origin.alt_m,
        dist_bottom=-d,
        dist_bottom_valid=True,
    )


def sensor_combined(s: tm.Snapshot, period_us: int = 10_000) -> px4.SensorCombined:
    """SensorCombined: gyro (rad/s) and accelerometer (specific force, m/s^2), body FRD."""
    e = s.estimate
    if e is None or e is tm.NOT_YET:  # exact (ideal realism), or no IMU sample yet
        acc, gyro = tm.specific_force_frd(s), np.asarray(s.rates_frd, dtype=float)
    else:  # the IMU model's sample (noise, bias), as HIGHRES_IMU sends it
        acc, gyro = np.asarray(e.imu_accel_frd), np.asarray(e.imu_gyro_frd)
    return px4.SensorCombined(
        timestamp=s.time_usec,
        gyro_rad=[float(v) for v in gyro],
        gyro_integral_dt=period_us,
        accelerometer_timestamp_relative=0,
        accelerometer_m_s2=[float(v) for v in acc],
        accelerometer_integral_dt=period_us,
    )


def esc_status(s: tm.Snapshot, omega_max_rad_s: float, armed: bool) -> px4.EscStatus:
    """EscStatus: rotor speeds in rpm per PX4 motor (ESC i = motor i + 1), 4 ESCs online."""
    reports = [px4.EscReport() for _ in range(8)]
    for i, u in enumerate(np.asarray(s.u_px4, dtype=float)[:4]):
        reports[i] = px4.EscReport(
            timestamp=s.time_usec,
            esc_rpm=int(round(u * omega_max_rad_s * _RAD_S_TO_RPM)),
            esc_address=i + 1,
            actuator_function=px4.ActuatorMotors.ACTUATOR_FUNCTION_MOTOR1 + i,
            esc_power=int(round(100 * min(max(u, 0.0), 1.0))),
        )
    return px4.EscStatus(
        timestamp=s.time_usec,
        counter=(s.time_usec // 1000) & 0xFFFF,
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


def vehicle_status(now_us: int, c: CommanderState, release: str) -> object:
    """VehicleStatus in the layout of PX4 ``release``."""
    cls = px4.topic_type("vehicle_status", release)
    return cls(
        timestamp=now_us,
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
