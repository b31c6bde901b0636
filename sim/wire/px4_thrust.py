"""PX4's thrust model: what the normalized motor values of ActuatorMotors mean.

PX4's output stage (the mixer module) reads ActuatorMotors ``control[i]`` as *relative
thrust* t in [0, 1] and turns it into the ESC signal s through the thrust curve of
``THR_MDL_FAC`` (f)::

    t = f s^2 + (1 - f) s,      s = (-(1 - f) + sqrt((1 - f)^2 + 4 f t)) / (2 f)   (f > 0)

With an ESC whose speed follows its signal (omega = s * QP_OMEGA_MAX), a rotor speed maps to
``t = f (omega/omega_max)^2 + (1 - f) (omega/omega_max)`` and back exactly, whatever f: the
companion sends t, PX4 outputs s, the rotor turns at omega. The rotor's thrust in newtons is
``CA_ROTOR{n}_CT * t`` by PX4's definition of CA_ROTOR{n}_CT; the project's model
(thrust = CT (omega/omega_max)^2, firmware_params.schema) agrees with it when f = 1, the
quadratic curve of a propeller. Values outside [0, 1] are clipped here (PX4 clamps to its
range too; negative thrust would need reversible motors), a NaN motor is stopped.
"""

from __future__ import annotations

import math

import numpy as np


def check_thrust_model_factor(factor: float) -> float:
    """THR_MDL_FAC as a float in [0, 1], or ValueError naming it."""
    f = float(factor)
    if not (math.isfinite(f) and 0.0 <= f <= 1.0):
        raise ValueError(f"THR_MDL_FAC must be within 0 .. 1, got {factor!r}")
    return f


def thrust_from_signal(signal: np.ndarray, factor: float) -> np.ndarray:
    """Relative thrust t for ESC signals s in [0, 1] (clipped): t = f s^2 + (1 - f) s."""
    f = check_thrust_model_factor(factor)
    s = np.clip(np.asarray(signal, dtype=float), 0.0, 1.0)
    return f * s * s + (1.0 - f) * s


def signal_from_thrust(thrust: np.ndarray, factor: float) -> np.ndarray:
    """Inverse of :func:`thrust_from_signal`: ESC signal s for relative thrust t (clipped)."""
    f = check_thrust_model_factor(factor)
    t = np.clip(np.asarray(thrust, dtype=float), 0.0, 1.0)
    if f < 1e-6:
        return t
    b = 1.0 - f
    # (-b + sqrt(b^2 + 4 f t)) / (2 f), written as 2 t / (b + sqrt(...)) so it stays accurate
    # as f -> 0; at t = 0 (and f = 1) the denominator vanishes, and s = 0.
    den = b + np.sqrt(b * b + 4.0 * f * t)
    return np.divide(2.0 * t, den, out=np.zeros_like(t), where=den > 0)


def thrust_from_speed(omega_rad_s: np.ndarray, omega_max_rad_s: float, factor: float) -> np.ndarray:
    """Relative thrust t (ActuatorMotors control) for rotor speeds, rad/s."""
    return thrust_from_signal(np.asarray(omega_rad_s, dtype=float) / omega_max_rad_s, factor)


def speed_from_thrust(thrust: np.ndarray, omega_max_rad_s: float, factor: float) -> np.ndarray:
    """Rotor speeds, rad/s, for relative thrusts t (what PX4's output makes of them)."""
    return signal_from_thrust(thrust, factor) * omega_max_rad_s
