"""PX4's rate-loop and allocation parameters as one frozen dataclass (vehicle and bridge).

The simulated vehicle runs its rate controller with them (:mod:`sim.vehicle.rate_control`);
the companion designs on a model of that loop with the same values
(:mod:`bridge.control.rate_plant`), read from the vehicle's parameters. PX4's names and
units: gains in normalized torque per rad/s, ``MC_*RATE_MAX`` in deg/s (converted here),
cut-offs in Hz.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from quadpayload.firmware_params.errors import ParamFileError

_AXES = ("ROLL", "PITCH", "YAW")
_INT_LIM = ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")
_RATE_MAX = ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX")


@dataclass(frozen=True)
class RateLoopParams:
    """The rate loop's parameters (PX4's defaults for a small quad).

    Attributes
    ----------
    p, i, d, ff, k
        ``MC_{ROLL,PITCH,YAW}RATE_{P,I,D,FF,K}``, per axis (roll, pitch, yaw).
    int_lim
        ``MC_{R,P,Y}R_INT_LIM``: integrator limits, normalized torque.
    rate_max_rad_s
        ``MC_{ROLL,PITCH,YAW}RATE_MAX``, rad/s (PX4 stores deg/s).
    yaw_torque_cutoff_hz
        ``MC_YAW_TQ_CUTOFF``: low-pass of the yaw torque, Hz (0: off).
    dgyro_cutoff_hz
        ``IMU_DGYRO_CUTOFF``: low-pass of the angular acceleration for the D term, Hz (0: off).
    loop_rate_hz
        ``IMU_GYRO_RATEMAX``: gyro samples, and rate-loop runs, per second.
    thrust_model_factor
        ``THR_MDL_FAC``: relative thrust t = f u^2 + (1 - f) u of the motor output u.
    airmode
        ``MC_AIRMODE`` (only 0, airmode off, is modelled).
    """

    p: tuple[float, float, float] = (0.15, 0.15, 0.2)
    i: tuple[float, float, float] = (0.2, 0.2, 0.1)
    d: tuple[float, float, float] = (0.003, 0.003, 0.0)
    ff: tuple[float, float, float] = (0.0, 0.0, 0.0)
    k: tuple[float, float, float] = (1.0, 1.0, 1.0)
    int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)
    rate_max_rad_s: tuple[float, float, float] = (
        math.radians(220.0), math.radians(220.0), math.radians(200.0),
    )  # fmt: skip
    yaw_torque_cutoff_hz: float = 2.0
    dgyro_cutoff_hz: float = 30.0
    loop_rate_hz: float = 400.0
    thrust_model_factor: float = 0.0
    airmode: int = 0

    def __post_init__(self) -> None:
        for name in ("p", "i", "d", "ff", "k", "int_lim", "rate_max_rad_s"):
            v = tuple(float(a) for a in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(a) and a >= 0 for a in v):
                raise ParamFileError(f"rate loop {name} must be 3 finite numbers >= 0, got {v}")
            object.__setattr__(self, name, v)
        for name in ("yaw_torque_cutoff_hz", "dgyro_cutoff_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParamFileError(f"rate loop {name} must be >= 0, got {v!r}")
        if not (math.isfinite(self.loop_rate_hz) and self.loop_rate_hz > 0):
            raise ParamFileError(f"IMU_GYRO_RATEMAX must be positive, got {self.loop_rate_hz!r}")
        if not (0.0 <= self.thrust_model_factor <= 1.0):
            raise ParamFileError(f"THR_MDL_FAC must lie in [0, 1], got {self.thrust_model_factor}")
        if self.airmode != 0:
            raise ParamFileError("MC_AIRMODE: only 0 (airmode off) is modelled", name="MC_AIRMODE")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> RateLoopParams:
        """From PX4-named parameters; absent ones take PX4's defaults."""
        d = cls()

        def axes(fmt: str | tuple[str, ...], default: tuple[float, ...]) -> tuple[float, ...]:
            names = fmt if isinstance(fmt, tuple) else tuple(fmt.format(a) for a in _AXES)
            return tuple(float(params.get(n, default[j])) for j, n in enumerate(names))

        rate_max = tuple(
            math.radians(float(params[n])) if n in params else d.rate_max_rad_s[j]
            for j, n in enumerate(_RATE_MAX)
        )
        return cls(
            p=axes("MC_{}RATE_P", d.p),  # type: ignore[arg-type]
            i=axes("MC_{}RATE_I", d.i),  # type: ignore[arg-type]
            d=axes("MC_{}RATE_D", d.d),  # type: ignore[arg-type]
            ff=axes("MC_{}RATE_FF", d.ff),  # type: ignore[arg-type]
            k=axes("MC_{}RATE_K", d.k),  # type: ignore[arg-type]
            int_lim=axes(_INT_LIM, d.int_lim),  # type: ignore[arg-type]
            rate_max_rad_s=rate_max,  # type: ignore[arg-type]
            yaw_torque_cutoff_hz=float(params.get("MC_YAW_TQ_CUTOFF", d.yaw_torque_cutoff_hz)),
            dgyro_cutoff_hz=float(params.get("IMU_DGYRO_CUTOFF", d.dgyro_cutoff_hz)),
            loop_rate_hz=float(params.get("IMU_GYRO_RATEMAX", d.loop_rate_hz)),
            thrust_model_factor=float(params.get("THR_MDL_FAC", d.thrust_model_factor)),
            airmode=int(params.get("MC_AIRMODE", d.airmode)),
        )

    @property
    def gain_p(self) -> np.ndarray:
        """K * P per axis (the parallel form's proportional gain)."""
        return np.multiply(self.k, self.p)

    @property
    def gain_i(self) -> np.ndarray:
        return np.multiply(self.k, self.i)

    @property
    def gain_d(self) -> np.ndarray:
        return np.multiply(self.k, self.d)
