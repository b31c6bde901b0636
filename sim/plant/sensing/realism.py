"""How real the vehicle is: every sensor, actuator and wind parameter, and the presets.

The values live in the airframe's parameters (``SIM_*``, like PX4's SIH simulator's ``SIH_*``),
so a ``.params`` file and PARAM_SET over MAVLink set them; the schema's defaults
(:mod:`quadpayload.firmware_params.schema`, also in the shipped ``.params`` file) are the
``nominal`` preset. ``--realism LEVEL`` replaces every ``SIM_*`` value with the preset's;
without it the file's values stand.

docs/vehicle.md lists each value with its source.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields

from quadpayload.firmware_params import ParamSet, QuadPayloadError

REALISM_LEVELS: tuple[str, ...] = ("ideal", "nominal", "harsh")

#: ``ideal``: today's vehicle exactly (exact, immediate telemetry; rotors follow at once; no
#: wind, no drag); the cable encoder at its finest resolution.
IDEAL: dict[str, float] = {
    "SIM_EST_RATE": 0.0,
    "SIM_EST_LAT": 0.0,
    "SIM_POS_NOISE": 0.0,
    "SIM_POS_RW": 0.0,
    "SIM_VEL_NOISE": 0.0,
    "SIM_ATT_NOISE": 0.0,
    "SIM_ATT_RW": 0.0,
    "SIM_GYR_NOISE": 0.0,
    "SIM_GYR_RW": 0.0,
    "SIM_ACC_NOISE": 0.0,
    "SIM_ACC_RW": 0.0,
    "SIM_CBL_RATE": 0.0,
    "SIM_CBL_BITS": 24,
    "SIM_CBL_NOISE": 0.0,
    "SIM_CBL_LAT": 0.0,
    "SIM_CBL_OFF_X": 0.0,
    "SIM_CBL_OFF_Y": 0.0,
    "SIM_ESC_RATE": 0.0,
    "SIM_ESC_NOISE": 0.0,
    "SIM_MOT_TAU": 0.0,
    "SIM_MOT_STEPS": 0,
    "SIM_CT_ERR": 0.0,
    "SIM_KM_ERR": 0.0,
    "SIM_WIND_N": 0.0,
    "SIM_WIND_E": 0.0,
    "SIM_WIND_W20": 0.0,
    "SIM_DRAG_PAY": 0.0,
}

#: ``harsh``: a plain-GNSS estimate (decimetres), a coarser, slower encoder, slower ESCs
#: with coarser commands, a few per cent of rotor-coefficient error, a breeze with light
#: turbulence.
HARSH: dict[str, float] = {
    "SIM_EST_RATE": 100.0,
    "SIM_EST_LAT": 0.020,
    "SIM_POS_NOISE": 0.3,
    "SIM_POS_RW": 0.05,
    "SIM_VEL_NOISE": 0.1,
    "SIM_ATT_NOISE": 0.015,
    "SIM_ATT_RW": 0.001,
    "SIM_GYR_NOISE": 0.008,
    "SIM_GYR_RW": 0.0003,
    "SIM_ACC_NOISE": 0.06,
    "SIM_ACC_RW": 0.003,
    "SIM_CBL_RATE": 100.0,
    "SIM_CBL_BITS": 10,
    "SIM_CBL_NOISE": 0.005,
    "SIM_CBL_LAT": 0.010,
    "SIM_CBL_OFF_X": 0.02,
    "SIM_CBL_OFF_Y": -0.015,
    "SIM_ESC_RATE": 50.0,
    "SIM_ESC_NOISE": 100.0,
    "SIM_MOT_TAU": 0.050,
    "SIM_MOT_STEPS": 1000,
    "SIM_CT_ERR": 0.05,
    "SIM_KM_ERR": 0.15,
    "SIM_WIND_N": 3.0,
    "SIM_WIND_E": 2.0,
    "SIM_WIND_W20": 7.7,
    "SIM_DRAG_PAY": 0.005,
}


def realism_of(params: Mapping[str, float]) -> Realism:
    """The ``SIM_*`` models of a parameter set; a bad combination is a user error
    (:class:`QuadPayloadError` naming the parameter)."""
    try:
        return Realism.from_params(params)
    except ValueError as exc:
        raise QuadPayloadError(str(exc)) from None


def apply_realism(params: ParamSet, level: str | None) -> ParamSet:
    """``params`` with every ``SIM_*`` value replaced by the preset ``level`` (None: as is)."""
    if level is None:
        return params
    return params.replace(**preset(level, ParamSet.defaults()))


def preset(level: str, schema_defaults: Mapping[str, float]) -> dict[str, float]:
    """The ``SIM_*`` values of a realism level (``nominal``: the schema's defaults)."""
    if level not in REALISM_LEVELS:
        raise ValueError(f"unknown realism {level!r}; use one of {', '.join(REALISM_LEVELS)}")
    if level == "nominal":
        return {n: float(schema_defaults[n]) for n in PARAM_NAMES}
    return dict(IDEAL if level == "ideal" else HARSH)


def _p(name: str) -> dict[str, str]:
    return {"param": name}


@dataclass(frozen=True)
class Realism:
    """Every sensor, actuator and wind parameter (SI units; 0 turns a model off).

    Attributes
    ----------
    est_rate_hz
        Estimator output rate (0: a sample at every telemetry instant).
    est_latency_s
        Time from an estimate's sample to its first use in telemetry.
    pos_noise_m, pos_rw_m_sqrt_s
        Position white noise (std per axis) and bias random-walk intensity.
    vel_noise_m_s
        Velocity white noise.
    att_noise_rad, att_rw_rad_sqrt_s
        Attitude white noise (per Euler angle) and bias random walk.
    gyro_noise_rad_s, gyro_rw_rad_s_sqrt_s
        Gyro white noise (HIGHRES_IMU, and the rates of ATTITUDE / ODOMETRY) and the raw gyro's
        bias random walk (HIGHRES_IMU only: an estimator removes it from the rates).
    accel_noise_m_s2, accel_rw_m_s2_sqrt_s
        Accelerometer white noise and bias random walk (HIGHRES_IMU).
    cable_rate_hz, cable_bits, cable_noise_rad, cable_latency_s, cable_offset_x_rad,
    cable_offset_y_rad
        The cable-angle encoder: sample rate (0: every telemetry instant), resolution (bits
        per revolution), white noise, latency, mounting offset per axis.
    esc_rate_hz, esc_noise_rpm
        ESC telemetry sample rate (0: every telemetry instant) and rpm white noise.
    motor_tau_s
        First-order rotor-speed time constant.
    motor_steps
        Command quantization: steps over [0, 1] (0: none).
    ct_error, km_error
        Relative error of the simulated rotors' thrust and moment coefficients against the
        airframe file (0.05: 5 % more).
    wind_north_m_s, wind_east_m_s
        Mean wind (the air's velocity, NED).
    wind_w20_m_s
        MIL-F-8785C turbulence: wind speed at 20 ft (0: no gusts).
    payload_drag_m2
        Drag area C_d A of the payload.
    """

    est_rate_hz: float = field(default=0.0, metadata=_p("SIM_EST_RATE"))
    est_latency_s: float = field(default=0.0, metadata=_p("SIM_EST_LAT"))
    pos_noise_m: float = field(default=0.0, metadata=_p("SIM_POS_NOISE"))
    pos_rw_m_sqrt_s: float = field(default=0.0, metadata=_p("SIM_POS_RW"))
    vel_noise_m_s: float = field(default=0.0, metadata=_p("SIM_VEL_NOISE"))
    att_noise_rad: float = field(default=0.0, metadata=_p("SIM_ATT_NOISE"))
    att_rw_rad_sqrt_s: float = field(default=0.0, metadata=_p("SIM_ATT_RW"))
    gyro_noise_rad_s: float = field(default=0.0, metadata=_p("SIM_GYR_NOISE"))
    gyro_rw_rad_s_sqrt_s: float = field(default=0.0, metadata=_p("SIM_GYR_RW"))
    accel_noise_m_s2: float = field(default=0.0, metadata=_p("SIM_ACC_NOISE"))
    accel_rw_m_s2_sqrt_s: float = field(default=0.0, metadata=_p("SIM_ACC_RW"))
    cable_rate_hz: float = field(default=0.0, metadata=_p("SIM_CBL_RATE"))
    cable_bits: int = field(default=24, metadata=_p("SIM_CBL_BITS"))
    cable_noise_rad: float = field(default=0.0, metadata=_p("SIM_CBL_NOISE"))
    cable_latency_s: float = field(default=0.0, metadata=_p("SIM_CBL_LAT"))
    cable_offset_x_rad: float = field(default=0.0, metadata=_p("SIM_CBL_OFF_X"))
    cable_offset_y_rad: float = field(default=0.0, metadata=_p("SIM_CBL_OFF_Y"))
    esc_rate_hz: float = field(default=0.0, metadata=_p("SIM_ESC_RATE"))
    esc_noise_rpm: float = field(default=0.0, metadata=_p("SIM_ESC_NOISE"))
    motor_tau_s: float = field(default=0.0, metadata=_p("SIM_MOT_TAU"))
    motor_steps: int = field(default=0, metadata=_p("SIM_MOT_STEPS"))
    ct_error: float = field(default=0.0, metadata=_p("SIM_CT_ERR"))
    km_error: float = field(default=0.0, metadata=_p("SIM_KM_ERR"))
    wind_north_m_s: float = field(default=0.0, metadata=_p("SIM_WIND_N"))
    wind_east_m_s: float = field(default=0.0, metadata=_p("SIM_WIND_E"))
    wind_w20_m_s: float = field(default=0.0, metadata=_p("SIM_WIND_W20"))
    payload_drag_m2: float = field(default=0.0, metadata=_p("SIM_DRAG_PAY"))

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"{f.metadata['param']} must be finite, got {v}")
            if f.name not in _SIGNED and v < 0:
                raise ValueError(f"{f.metadata['param']} must be >= 0, got {v}")
        if not 1 <= self.cable_bits <= 30:
            raise ValueError(f"SIM_CBL_BITS must be 1..30, got {self.cable_bits}")
        if not (-1.0 < self.ct_error and -1.0 < self.km_error):
            raise ValueError("SIM_CT_ERR and SIM_KM_ERR must be above -1 (a rotor with no thrust)")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> Realism:
        """From a parameter set holding every ``SIM_*`` name of :data:`PARAM_NAMES`."""
        kw = {}
        for f in fields(cls):
            v = params[f.metadata["param"]]
            kw[f.name] = int(v) if f.type in ("int", int) else float(v)
        return cls(**kw)

    @property
    def is_ideal(self) -> bool:
        """Every model off: telemetry is today's exact one."""
        return self == Realism.from_params(IDEAL)


_SIGNED = frozenset(
    {
        "cable_offset_x_rad",
        "cable_offset_y_rad",
        "ct_error",
        "km_error",
        "wind_north_m_s",
        "wind_east_m_s",
    }
)
#: Every ``SIM_*`` parameter the models read, in the dataclass's order.
PARAM_NAMES: tuple[str, ...] = tuple(f.metadata["param"] for f in fields(Realism))
