"""The one home of every parameter this project reads: name, type, unit, range, default.

PX4's own names are used wherever PX4 has the quantity (``CA_ROTOR{n}_*`` for the rotor
geometry and coefficients, ``COM_*`` for failsafes, ``MAV_*`` for identity, ``SIH_LOC_*`` for
the simulated geodetic origin). Quantities PX4 has no parameter for carry the project prefix
``QP_``.

Rotor coefficients are carried in PX4's normalised form, so there is a single source of
truth for them: with ``u = omega / QP_OMEGA_MAX`` a rotor's thrust is ``CT * u**2`` and its
yaw moment (FRD) is ``KM * CT * u**2``. The paper's kF and kM follow as
``kF = CT / QP_OMEGA_MAX**2`` and ``kM = |KM| * kF / arm_length``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

MAX_NAME_LENGTH = 16  # MAVLink param_id is char[16]


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE codes used in ``.params`` files and PARAM_VALUE."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """Schema entry of one parameter.

    Attributes
    ----------
    name
        Parameter name, at most 16 characters.
    type
        INT32 or REAL32.
    default
        Default value (used when the parameter is not required and absent).
    minimum, maximum
        Inclusive range.
    unit
        SI unit, or ``""`` for dimensionless / enumerations.
    description
        One line for the docs table and ground stations.
    required
        Whether a ``.params`` file must give it (physics parameters have no safe default).
    allowed
        For enumerations, the accepted values.
    """

    name: str
    type: ParamType
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    required: bool = False
    allowed: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.name) > MAX_NAME_LENGTH:
            raise ValueError(f"parameter name {self.name!r} is longer than 16 characters")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"default of {self.name} is outside its range")


def _rotor_specs(index: int, px: float, py: float, km: float) -> list[ParamSpec]:
    n = index
    return [
        ParamSpec(
            f"CA_ROTOR{n}_PX",
            ParamType.REAL32,
            px,
            -10.0,
            10.0,
            "m",
            f"Rotor {n} position, forward (FRD body frame)",
            required=True,
        ),
        ParamSpec(
            f"CA_ROTOR{n}_PY",
            ParamType.REAL32,
            py,
            -10.0,
            10.0,
            "m",
            f"Rotor {n} position, right (FRD body frame)",
            required=True,
        ),
        ParamSpec(
            f"CA_ROTOR{n}_PZ",
            ParamType.REAL32,
            0.0,
            -10.0,
            10.0,
            "m",
            f"Rotor {n} position, down (FRD body frame)",
            required=True,
        ),
        ParamSpec(
            f"CA_ROTOR{n}_KM",
            ParamType.REAL32,
            km,
            -1.0,
            1.0,
            "m",
            f"Rotor {n} moment ratio: yaw moment / thrust, positive for a CCW rotor",
            required=True,
        ),
        ParamSpec(
            f"CA_ROTOR{n}_CT",
            ParamType.REAL32,
            3.0,
            0.001,
            1000.0,
            "N",
            f"Rotor {n} thrust at full command: thrust = CT * u^2",
            required=True,
        ),
    ]


# Paper values: LQ = 0.17 m, kF = 3e-6 N s^2, kM = 1.1393e-7 N s^2, omega_max = 1000 rad/s.
_KM_PAPER = 0.17 * 1.1393e-7 / 3.0e-6

_SPECS: list[ParamSpec] = [
    ParamSpec("MAV_SYS_ID", ParamType.INT32, 1, 1, 255, "", "MAVLink system id of the vehicle"),
    ParamSpec(
        "MAV_COMP_ID", ParamType.INT32, 1, 1, 255, "", "MAVLink component id of the autopilot"
    ),
    ParamSpec(
        "CA_AIRFRAME", ParamType.INT32, 0, 0, 0, "", "Airframe type: 0 = multirotor", allowed=(0,)
    ),
    ParamSpec(
        "CA_ROTOR_COUNT",
        ParamType.INT32,
        4,
        4,
        4,
        "",
        "Number of rotors (the payload model is a quadcopter)",
        required=True,
        allowed=(4,),
    ),
    # PX4 'quad +': motor 1 right, 2 left (CCW), 3 front, 4 rear (CW).
    *_rotor_specs(0, 0.0, 0.17, _KM_PAPER),
    *_rotor_specs(1, 0.0, -0.17, _KM_PAPER),
    *_rotor_specs(2, 0.17, 0.0, -_KM_PAPER),
    *_rotor_specs(3, -0.17, 0.0, -_KM_PAPER),
    ParamSpec(
        "COM_OF_LOSS_T",
        ParamType.REAL32,
        1.0,
        0.0,
        60.0,
        "s",
        "Time without offboard motor commands before the failsafe action",
    ),
    ParamSpec(
        "COM_OBL_RC_ACT",
        ParamType.INT32,
        5,
        0,
        7,
        "",
        "Offboard-loss action (PX4's values): 0 Position, 1 Altitude, 2 Manual, 3 Return, "
        "4 Land, 5 Hold, 6 Terminate, 7 Disarm; without RC the simulator takes 0-3 as Hold",
        allowed=(0, 1, 2, 3, 4, 5, 6, 7),
    ),
    ParamSpec(
        "THR_MDL_FAC",
        ParamType.REAL32,
        0.0,
        0.0,
        1.0,
        "",
        "PX4 thrust curve: relative thrust = f s^2 + (1 - f) s of the ESC signal s",
    ),
    ParamSpec(
        "COM_DISARM_LAND",
        ParamType.REAL32,
        2.0,
        -1.0,
        20.0,
        "s",
        "Time after landing before automatic disarm (-1 disables)",
    ),
    ParamSpec(
        "COM_DISARM_PRFLT",
        ParamType.REAL32,
        10.0,
        -1.0,
        20.0,
        "s",
        "Time after arming on the ground without a takeoff before automatic disarm (-1 disables)",
    ),
    ParamSpec(
        "MIS_TAKEOFF_ALT",
        ParamType.REAL32,
        2.5,
        0.0,
        80.0,
        "m",
        "Takeoff altitude above home when MAV_CMD_NAV_TAKEOFF gives none (NaN)",
    ),
    ParamSpec(
        "SIH_LOC_LAT0",
        ParamType.INT32,
        473977420,
        -900000000,
        900000000,
        "1e-7 deg",
        "Geodetic latitude of the local origin (PX4 SIH default: Zurich)",
    ),
    ParamSpec(
        "SIH_LOC_LON0",
        ParamType.INT32,
        85455940,
        -1800000000,
        1800000000,
        "1e-7 deg",
        "Geodetic longitude of the local origin",
    ),
    ParamSpec(
        "SIH_LOC_H0",
        ParamType.REAL32,
        489.4,
        -420.0,
        8848.0,
        "m",
        "Altitude (AMSL) of the local origin",
    ),
    ParamSpec(
        "QP_MASS_QUAD",
        ParamType.REAL32,
        0.55,
        0.01,
        100.0,
        "kg",
        "Mass of the quadcopter without payload (mQ)",
        required=True,
    ),
    ParamSpec(
        "QP_MASS_PAY",
        ParamType.REAL32,
        0.05,
        0.001,
        100.0,
        "kg",
        "Mass of the cable-suspended payload (mP)",
        required=True,
    ),
    ParamSpec(
        "QP_CABLE_LEN",
        ParamType.REAL32,
        0.5,
        0.05,
        20.0,
        "m",
        "Cable length from the attachment point to the payload (Lr)",
        required=True,
    ),
    ParamSpec(
        "QP_GRAVITY",
        ParamType.REAL32,
        9.8,
        0.1,
        30.0,
        "m/s^2",
        "Gravitational acceleration (g)",
        required=True,
    ),
    ParamSpec(
        "QP_IXX",
        ParamType.REAL32,
        2.3032e-3,
        1e-6,
        10.0,
        "kg m^2",
        "Quadcopter moment of inertia about body x (Ix)",
        required=True,
    ),
    ParamSpec(
        "QP_IYY",
        ParamType.REAL32,
        2.8560e-3,
        1e-6,
        10.0,
        "kg m^2",
        "Quadcopter moment of inertia about body y (Iy)",
        required=True,
    ),
    ParamSpec(
        "QP_IZZ",
        ParamType.REAL32,
        4.5958e-3,
        1e-6,
        10.0,
        "kg m^2",
        "Quadcopter moment of inertia about body z (Iz)",
        required=True,
    ),
    ParamSpec(
        "QP_OMEGA_MAX",
        ParamType.REAL32,
        1000.0,
        1.0,
        100000.0,
        "rad/s",
        "Rotor speed at full command u = 1",
        required=True,
    ),
]


def _rate_loop_specs() -> list[ParamSpec]:
    """PX4's multicopter rate loop and allocation (mc_rate_control, control_allocator,
    sensors): PX4's names, units and defaults (sim/vehicle/rate_control.py, docs/vehicle.md)."""
    specs = []
    axes = (("ROLL", "R", 0.15, 0.2, 0.003, 220.0), ("PITCH", "P", 0.15, 0.2, 0.003, 220.0),
            ("YAW", "Y", 0.2, 0.1, 0.0, 200.0))  # fmt: skip
    for axis, short, p, i, d, rmax in axes:
        low = axis.lower()
        specs += [
            ParamSpec(
                f"MC_{axis}RATE_P",
                ParamType.REAL32,
                p,
                0.0,
                1.0,
                "",
                f"{axis.title()} rate P gain: normalized torque per rad/s of error",
            ),
            ParamSpec(
                f"MC_{axis}RATE_I",
                ParamType.REAL32,
                i,
                0.0,
                10.0,
                "",
                f"{axis.title()} rate I gain: normalized torque per rad of error",
            ),
            ParamSpec(
                f"MC_{axis}RATE_D",
                ParamType.REAL32,
                d,
                0.0,
                0.1,
                "",
                f"{axis.title()} rate D gain: normalized torque per rad/s^2",
            ),
            ParamSpec(
                f"MC_{axis}RATE_FF",
                ParamType.REAL32,
                0.0,
                0.0,
                10.0,
                "",
                f"{axis.title()} rate feed-forward: normalized torque per rad/s",
            ),
            ParamSpec(
                f"MC_{axis}RATE_K",
                ParamType.REAL32,
                1.0,
                0.01,
                5.0,
                "",
                f"{axis.title()} rate controller gain (scales P, I and D)",
            ),
            ParamSpec(
                f"MC_{short}R_INT_LIM",
                ParamType.REAL32,
                0.3,
                0.0,
                1.0,
                "",
                f"{axis.title()} rate integrator limit (normalized torque)",
            ),
            ParamSpec(
                f"MC_{axis}RATE_MAX",
                ParamType.REAL32,
                rmax,
                0.0,
                1800.0,
                "deg/s",
                f"Max {low} rate (PX4's attitude-loop limit; the bridge keeps its "
                "setpoints inside it)",
            ),
        ]
    specs += [
        ParamSpec(
            "MC_YAW_TQ_CUTOFF",
            ParamType.REAL32,
            2.0,
            0.0,
            10.0,
            "Hz",
            "Low-pass cut-off of the yaw torque setpoint (0: off)",
        ),
        ParamSpec(
            "IMU_DGYRO_CUTOFF",
            ParamType.REAL32,
            30.0,
            0.0,
            1000.0,
            "Hz",
            "Low-pass cut-off of the angular acceleration for the rate D term (0: off)",
        ),
        ParamSpec(
            "IMU_GYRO_RATEMAX",
            ParamType.INT32,
            400,
            100,
            2000,
            "Hz",
            "Gyro rate, and rate-controller runs per second",
            allowed=(100, 250, 400, 800, 1000, 2000),
        ),
        ParamSpec(
            "MC_AIRMODE",
            ParamType.INT32,
            0,
            0,
            0,
            "",
            "Airmode: 0 = off (thrust only ever lowered to keep torque)",
            allowed=(0,),
        ),
    ]
    return specs


_SPECS += _rate_loop_specs()


def _sim(
    name: str, default: float, lo: float, hi: float, unit: str, text: str, integer: bool = False
) -> ParamSpec:
    return ParamSpec(name, ParamType.INT32 if integer else ParamType.REAL32, default, lo, hi, unit,
                     "Simulator: " + text)  # fmt: skip


# The simulated vehicle's sensors, actuators and air (SIH_-like, simulator only). Defaults are
# the `nominal` realism preset (docs/vehicle.md gives each value's source); `ideal` and
# `harsh` are in quadpayload.sim.vehicle.sensors.realism.
_SIM_SPECS: list[ParamSpec] = [
    _sim(
        "SIM_EST_RATE",
        250.0,
        0.0,
        1000.0,
        "Hz",
        "estimator output rate (0: every telemetry instant)",
    ),
    _sim("SIM_EST_LAT", 0.010, 0.0, 0.5, "s", "estimate latency, sample to telemetry"),
    _sim("SIM_POS_NOISE", 0.01, 0.0, 10.0, "m", "estimated position white noise (std per axis)"),
    _sim("SIM_POS_RW", 0.0013, 0.0, 1.0, "m/s^0.5", "estimated position bias random walk"),
    _sim("SIM_VEL_NOISE", 0.02, 0.0, 10.0, "m/s", "estimated velocity white noise"),
    _sim("SIM_ATT_NOISE", 0.005, 0.0, 0.5, "rad", "estimated attitude white noise (per angle)"),
    _sim("SIM_ATT_RW", 0.0003, 0.0, 0.1, "rad/s^0.5", "estimated attitude bias random walk"),
    _sim("SIM_GYR_NOISE", 0.0027, 0.0, 1.0, "rad/s", "gyro white noise (IMU and reported rates)"),
    _sim("SIM_GYR_RW", 0.0001, 0.0, 0.1, "rad/s^1.5", "gyro bias random walk (HIGHRES_IMU)"),
    _sim("SIM_ACC_NOISE", 0.019, 0.0, 10.0, "m/s^2", "accelerometer white noise"),
    _sim("SIM_ACC_RW", 0.001, 0.0, 1.0, "m/s^2.5", "accelerometer bias random walk"),
    _sim(
        "SIM_CBL_RATE",
        200.0,
        0.0,
        1000.0,
        "Hz",
        "cable encoder sample rate (0: every telemetry instant)",
    ),
    _sim(
        "SIM_CBL_BITS", 12, 1, 30, "", "cable encoder resolution, bits per revolution", integer=True
    ),
    _sim("SIM_CBL_NOISE", 0.0015, 0.0, 0.5, "rad", "cable encoder white noise per axis"),
    _sim("SIM_CBL_LAT", 0.005, 0.0, 0.5, "s", "cable encoder latency"),
    _sim("SIM_CBL_OFF_X", 0.005, -0.5, 0.5, "rad", "cable encoder mounting offset, x axis"),
    _sim("SIM_CBL_OFF_Y", -0.003, -0.5, 0.5, "rad", "cable encoder mounting offset, y axis"),
    _sim(
        "SIM_ESC_RATE",
        100.0,
        0.0,
        1000.0,
        "Hz",
        "ESC speed telemetry rate (0: every telemetry instant)",
    ),
    _sim("SIM_ESC_NOISE", 30.0, 0.0, 10000.0, "rpm", "ESC speed telemetry white noise"),
    _sim("SIM_MOT_TAU", 0.030, 0.0, 1.0, "s", "rotor speed first-order time constant"),
    _sim(
        "SIM_MOT_STEPS",
        2000,
        0,
        65535,
        "",
        "motor command quantization steps over [0, 1] (0: none)",
        integer=True,
    ),
    _sim("SIM_CT_ERR", 0.0, -0.5, 0.5, "", "rotor thrust coefficient error against CA_ROTORn_CT"),
    _sim("SIM_KM_ERR", 0.0, -0.5, 0.5, "", "rotor moment coefficient error against CA_ROTORn_KM"),
    _sim("SIM_WIND_N", 0.0, -50.0, 50.0, "m/s", "mean wind, north component (air velocity)"),
    _sim("SIM_WIND_E", 0.0, -50.0, 50.0, "m/s", "mean wind, east component (air velocity)"),
    _sim(
        "SIM_WIND_W20",
        0.0,
        0.0,
        50.0,
        "m/s",
        "turbulence (MIL-F-8785C Dryden): wind speed at 20 ft",
    ),
    _sim("SIM_DRAG_PAY", 0.0, 0.0, 10.0, "m^2", "payload drag area C_d A"),
    _sim(
        "SIM_DRAG_QUAD",
        0.0,
        0.0,
        100.0,
        "N/(m/s)",
        "quad drag, linear in air-relative velocity (PX4 SIH_KDV)",
    ),
]

_SPECS += _SIM_SPECS

SCHEMA: dict[str, ParamSpec] = {spec.name: spec for spec in _SPECS}
if len(SCHEMA) != len(_SPECS):  # pragma: no cover - guards edits of the table above
    raise RuntimeError("duplicate parameter in schema")

#: Parameters that the plant model depends on (a change calls for re-synthesis).
PHYSICS_PARAMS: tuple[str, ...] = tuple(
    s.name for s in _SPECS if s.name.startswith(("QP_", "CA_ROTOR"))
)


def render_markdown_table() -> str:
    """Render the schema as the Markdown table in ``docs/parameters.md``."""
    lines = [
        "| Name | Type | Unit | Range | Default | Required | Description |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in _SPECS:
        if s.allowed is not None:
            rng = "{" + ", ".join(str(v) for v in s.allowed) + "}"
        else:
            rng = f"{_fmt(s, s.minimum)} .. {_fmt(s, s.maximum)}"
        lines.append(
            f"| `{s.name}` | {s.type.name} | {s.unit or '-'} | {rng} | {_fmt(s, s.default)} | "
            f"{'yes' if s.required else 'no'} | {s.description} |"
        )
    return "\n".join(lines) + "\n"


def _fmt(spec: ParamSpec, value: float) -> str:
    if spec.type is ParamType.INT32:
        return str(int(value))
    return f"{value:.6g}"
