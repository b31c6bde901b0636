"""What PX4's simulator interface expects of a simulator: HIL_SENSOR, HIL_GPS and
HIL_STATE_QUATERNION of one physics instant, as pure functions of a telemetry snapshot.

Units and frames as PX4's ``simulator_mavlink`` reads them (PX4-Autopilot
``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp``): accelerometer (specific
force) in m/s^2 and gyro in rad/s in the body frame FRD, magnetometer in gauss (FRD), absolute
and differential pressure in hPa, pressure altitude in m, temperature in degC; HIL_GPS with
latitude/longitude in 1e-7 deg, altitude in mm (MSL), eph/epv in cm, velocities in cm/s
(NED), course over ground in cdeg. ``fields_updated`` uses PX4's ``SensorSource`` bits.

Noise defaults are those of PX4's Gazebo-classic iris model (its ``rotors_gazebo_imu_plugin``:
gyroscope noise density 0.00018665 rad/s/sqrt(Hz), accelerometer 0.00186 m/s^2/sqrt(Hz)),
taken as white noise at the sample rate; GPS and baro at the levels of an uncorrected GNSS
receiver and a MEMS barometer (see docs/px4_sitl.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.state import flip3
from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.wire.dialect import mavlink as mav

#: PX4's ``SensorSource`` bits of HIL_SENSOR.fields_updated.
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_BARO = 0b1101000000000
FIELDS_DIFF_PRESS = 0b10000000000
FIELDS_IMU = FIELDS_ACCEL | FIELDS_GYRO
#: Standard gravity PX4 uses for the accelerometer's scale, m/s^2.
ONE_G = 9.80665
#: Sea-level pressure of the ISA, hPa, and the temperature lapse rate, K/m.
ISA_P0_HPA = 1013.25
ISA_T0_C = 15.0
ISA_LAPSE_K_M = 0.0065


@dataclass(frozen=True)
class HilNoise:
    """Sensor noise of the PX4 backend (standard deviations per sample; 0 disables).

    Attributes
    ----------
    accel_m_s2, gyro_rad_s
        White noise at 250 Hz: Gazebo-classic iris densities times sqrt(250 Hz).
    mag_gauss
        Magnetometer white noise.
    baro_m
        Barometric altitude noise (applied to the pressure through the ISA), m.
    gps_horizontal_m, gps_vertical_m
        GNSS position noise (white, per fix), m; also reported as eph/epv.
    gps_velocity_m_s
        GNSS velocity noise, m/s.
    """

    accel_m_s2: float = 0.00186 * math.sqrt(250.0)
    gyro_rad_s: float = 0.00018665 * math.sqrt(250.0)
    mag_gauss: float = 0.002
    baro_m: float = 0.05
    gps_horizontal_m: float = 0.3
    gps_vertical_m: float = 0.5
    gps_velocity_m_s: float = 0.05

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            check_positive(f"HilNoise.{name}", value, ValueError, allow_zero=True)


NO_NOISE = HilNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def isa_pressure_hpa(altitude_msl_m: float) -> float:
    """Pressure of the International Standard Atmosphere at an altitude (troposphere), hPa."""
    return ISA_P0_HPA * (1.0 - 2.25577e-5 * altitude_msl_m) ** 5.25588


def isa_altitude_m(pressure_hpa: float) -> float:
    """The altitude of an ISA pressure (inverse of :func:`isa_pressure_hpa`), m."""
    return (1.0 - (pressure_hpa / ISA_P0_HPA) ** (1.0 / 5.25588)) / 2.25577e-5


def magnetic_field_frd(s: tm.Snapshot) -> tuple[float, float, float]:
    """Earth's field (:data:`quadpayload.sim.vehicle.telemetry.MAG_NED_GAUSS`) in FRD, gauss."""
    r = np.array(s._rot).reshape(3, 3)  # body FLU -> world NWU
    b_flu = r.T @ np.array(flip3(*tm.MAG_NED_GAUSS))
    return flip3(float(b_flu[0]), float(b_flu[1]), float(b_flu[2]))


def altitude_msl_m(s: tm.Snapshot) -> float:
    """The quad's altitude above mean sea level, m (origin altitude + height)."""
    return s.origin.alt_m - s.quad_position_ned[2]


def hil_sensor(
    s: tm.Snapshot, rng: np.random.Generator, noise: HilNoise, fields: int, sensor_id: int = 0
) -> mav.MAVLink_message:
    """HIL_SENSOR of the snapshot (noise drawn from ``rng`` for the fields sent)."""
    acc = np.asarray(tm.specific_force_frd(s))
    gyro = np.asarray(s.rates_frd)
    mag = np.asarray(magnetic_field_frd(s))
    if fields & FIELDS_ACCEL:
        acc = acc + rng.normal(0.0, noise.accel_m_s2, 3) if noise.accel_m_s2 else acc
    if fields & FIELDS_GYRO:
        gyro = gyro + rng.normal(0.0, noise.gyro_rad_s, 3) if noise.gyro_rad_s else gyro
    if fields & FIELDS_MAG:
        mag = mag + rng.normal(0.0, noise.mag_gauss, 3) if noise.mag_gauss else mag
    alt = altitude_msl_m(s)
    if fields & FIELDS_BARO and noise.baro_m:
        alt += float(rng.normal(0.0, noise.baro_m))
    temperature = ISA_T0_C - ISA_LAPSE_K_M * alt
    return mav.MAVLink_hil_sensor_message(
        s.time_usec, *acc.tolist(), *gyro.tolist(), *mag.tolist(), isa_pressure_hpa(alt), 0.0,
        alt, temperature, fields, sensor_id,
    )  # fmt: skip


def hil_gps(s: tm.Snapshot, rng: np.random.Generator, noise: HilNoise) -> mav.MAVLink_message:
    """HIL_GPS of the snapshot: a 3D fix with 10 satellites, noisy position and velocity."""
    n, e, d = s.quad_position_ned
    vn, ve, vd = s.quad_velocity_ned
    if noise.gps_horizontal_m or noise.gps_vertical_m:
        dn, de = rng.normal(0.0, noise.gps_horizontal_m, 2) if noise.gps_horizontal_m else (0, 0)
        n, e = n + float(dn), e + float(de)
        d += float(rng.normal(0.0, noise.gps_vertical_m)) if noise.gps_vertical_m else 0.0
    if noise.gps_velocity_m_s:
        vn, ve, vd = (v + float(rng.normal(0.0, noise.gps_velocity_m_s)) for v in (vn, ve, vd))
    lat0, lon0 = s.origin.lat_e7 * 1e-7, s.origin.lon_e7 * 1e-7
    lat, lon = tm.local_to_geodetic(n, e, lat0, lon0)
    ground_speed = math.hypot(vn, ve)
    cog = 65535 if ground_speed < 0.05 else round(math.degrees(math.atan2(ve, vn)) % 360 * 100)
    return mav.MAVLink_hil_gps_message(
        s.time_usec, 3, round(lat * 1e7), round(lon * 1e7), round((s.origin.alt_m - d) * 1e3),
        max(1, round(noise.gps_horizontal_m * 100)), max(1, round(noise.gps_vertical_m * 100)),
        round(ground_speed * 100), round(vn * 100), round(ve * 100), round(vd * 100), cog, 10, 0,
        0,
    )  # fmt: skip


def hil_state_quaternion(s: tm.Snapshot) -> mav.MAVLink_message:
    """HIL_STATE_QUATERNION: the quad's true state (PX4 publishes it as ground truth)."""
    n, e, d = s.quad_position_ned
    vn, ve, vd = s.quad_velocity_ned
    lat, lon = tm.local_to_geodetic(n, e, s.origin.lat_e7 * 1e-7, s.origin.lon_e7 * 1e-7)
    acc_mg = [max(-32768, min(32767, round(a / ONE_G * 1000))) for a in tm.specific_force_frd(s)]
    return mav.MAVLink_hil_state_quaternion_message(
        s.time_usec, list(tm.quaternion_from_euler(*s.euler)), *s.rates_frd, round(lat * 1e7),
        round(lon * 1e7), round((s.origin.alt_m - d) * 1e3),
        *(max(-32768, min(32767, round(v * 100))) for v in (vn, ve, vd)), 0, 0, *acc_mg,
    )  # fmt: skip
