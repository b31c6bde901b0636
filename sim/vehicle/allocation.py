"""PX4's multirotor control allocation: effectiveness, normalized pseudo-inverse, airmode off.

What PX4 does (``ActuatorEffectivenessRotors``, ``ControlAllocationPseudoInverse``,
``ControlAllocationSequentialDesaturation`` with ``MC_AIRMODE = 0``, the motors' thrust curve
``THR_MDL_FAC``), written again from its description, not copied. The effectiveness and the
normalized mix are :mod:`quadpayload.sim.wire.px4_mixing`'s, which the bridge shares:

- **Effectiveness** of rotor i (FRD body frame, upward axis a = (0, 0, -1)): thrust
  ``CT_i a`` and moment ``CT_i (r_i x a) - CT_i KM_i a`` per unit of its actuator value.
- **Mix**: the pseudo-inverse of the 6 x n effectiveness, its columns scaled so that a
  normalized torque of 1 drives the rotors by about one unit (roll and pitch share one scale,
  ``sqrt(max(|col_roll|^2, |col_pitch|^2) / (n / 2))``; yaw its largest entry; thrust the mean
  norm of the rotors' thrust rows). The controllers' torque and thrust setpoints are in these
  normalized units; ``scale`` maps them back: physical = normalized / scale.
- **Airmode off**: mix roll, pitch and thrust; desaturate by *reducing* thrust only, then by
  roll, then by pitch; add yaw and desaturate it against a 15 % raised upper limit, then
  reduce thrust once more; clip to [0, 1]. The torque left unallocated tells the rate
  controller which axes saturated (its integrator stops winding that way).
- **Thrust curve**: an actuator value t (relative thrust) becomes the motor output u with
  ``t = f u^2 + (1 - f) u`` (``f = THR_MDL_FAC``); f = 0 is PX4's linear default, f = 1 a pure
  quadratic, which is what a rotor with ``omega = u * QP_OMEGA_MAX`` and ``thrust = CT u^2``
  has.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from quadpayload.firmware_params import Airframe
from quadpayload.sim.wire.px4_mixing import effectiveness, normalized_mix

#: Control axes of the 6-vector of setpoints (PX4's order).
ROLL, PITCH, YAW, THRUST_X, THRUST_Y, THRUST_Z = range(6)
#: Actuators with a weaker effectiveness than this are not used to desaturate (PX4).
DESATURATION_MIN_EFFECTIVENESS = 0.2
#: Yaw may use this fraction of the output range above the upper limit while desaturating.
YAW_HEADROOM = 0.15
_EPS = 1.1920929e-07  # FLT_EPSILON


def thrust_curve(t: np.ndarray, factor: float) -> np.ndarray:
    """Motor output u for relative thrust t (``t = f u^2 + (1 - f) u``, PX4's THR_MDL_FAC)."""
    t = np.asarray(t, dtype=float)
    if not (_EPS < factor <= 1.0):
        return t.copy()
    a, b = factor, 1.0 - factor
    tmp1, tmp2 = b / (2.0 * a), b * b / (4.0 * a * a)
    out = t.copy()
    pos = t > _EPS
    out[pos] = -tmp1 + np.sqrt(tmp2 + t[pos] / a)
    return out


@dataclass(frozen=True)
class Allocation:
    """One allocation's result.

    Attributes
    ----------
    actuators
        Relative thrust per rotor in [0, 1], PX4 motor order (before the thrust curve).
    outputs
        Motor outputs u in [0, 1] after the thrust curve (``omega = u * QP_OMEGA_MAX``).
    unallocated
        Normalized setpoint minus what the clipped actuators achieve (6).
    """

    actuators: np.ndarray
    outputs: np.ndarray
    unallocated: np.ndarray

    @property
    def saturated_positive(self) -> np.ndarray:
        """Per torque axis: more positive torque was asked than allocated."""
        return self.unallocated[:3] > _EPS

    @property
    def saturated_negative(self) -> np.ndarray:
        return self.unallocated[:3] < -_EPS


class Allocator:
    """PX4's sequential-desaturation allocator with airmode off for one airframe.

    Parameters
    ----------
    airframe
        Rotor geometry and coefficients (``CA_ROTOR{n}_*``).
    thrust_model_factor
        ``THR_MDL_FAC`` in [0, 1].
    """

    def __init__(self, airframe: Airframe, thrust_model_factor: float = 0.0) -> None:
        if not (math.isfinite(thrust_model_factor) and 0.0 <= thrust_model_factor <= 1.0):
            raise ValueError(f"THR_MDL_FAC must lie in [0, 1], got {thrust_model_factor!r}")
        self.E = effectiveness(airframe)
        self.mix, self.scale = normalized_mix(self.E)
        self.thrust_model_factor = float(thrust_model_factor)
        self.n = self.E.shape[1]
        self.lo = np.zeros(self.n)
        self.hi = np.ones(self.n)

    def allocate(self, control: Sequence[float]) -> Allocation:
        """Actuators for the normalized setpoint ``[torque FRD (3); thrust FRD (3)]``."""
        c = np.ascontiguousarray(control, dtype=float)
        act, allocated = _allocate_airmode_off(self.mix, self.E, self.scale, c, self.lo, self.hi)
        return Allocation(act, thrust_curve(act, self.thrust_model_factor), c - allocated)


# The allocation runs at the gyro rate (400 Hz) inside the vehicle's loop: compiled, it takes
# microseconds instead of the ~0.5 ms of the same steps on small numpy arrays.
@numba.njit(cache=True, nogil=True)
def _desaturation_gain(vec, act, lo, hi):
    """k_min + k_max of PX4's computeDesaturationGain (weak actuators skipped)."""
    k_min = 0.0
    k_max = 0.0
    for i in range(act.shape[0]):
        if abs(vec[i]) < DESATURATION_MIN_EFFECTIVENESS:
            continue
        if act[i] < lo[i]:
            k = (lo[i] - act[i]) / vec[i]
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if act[i] > hi[i]:
            k = (hi[i] - act[i]) / vec[i]
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


@numba.njit(cache=True, nogil=True)
def _desaturate(act, vec, lo, hi, increase_only):
    """Move ``act`` along ``vec`` to reduce the saturation, then half a step more (PX4)."""
    gain = _desaturation_gain(vec, act, lo, hi)
    if increase_only and gain < 0.0:
        return
    for i in range(act.shape[0]):
        act[i] += gain * vec[i]
    gain = 0.5 * _desaturation_gain(vec, act, lo, hi)
    for i in range(act.shape[0]):
        act[i] += gain * vec[i]


@numba.njit(cache=True, nogil=True)
def _allocate_airmode_off(mix, E, scale, c, lo, hi):
    """Airmode off (module docstring): actuators clipped to [lo, hi] and what they achieve
    (normalized)."""
    n = mix.shape[0]
    act = np.empty(n)
    for i in range(n):
        act[i] = (
            mix[i, ROLL] * c[ROLL]
            + mix[i, PITCH] * c[PITCH]
            + mix[i, THRUST_X] * c[THRUST_X]
            + mix[i, THRUST_Y] * c[THRUST_Y]
            + mix[i, THRUST_Z] * c[THRUST_Z]
        )
    thrust_z = np.ascontiguousarray(mix[:, THRUST_Z])
    _desaturate(act, thrust_z, lo, hi, True)  # only ever lower the thrust
    _desaturate(act, np.ascontiguousarray(mix[:, ROLL]), lo, hi, False)
    _desaturate(act, np.ascontiguousarray(mix[:, PITCH]), lo, hi, False)
    # Yaw last, with some headroom above the limit, then the thrust down once more.
    yaw = np.ascontiguousarray(mix[:, YAW])
    for i in range(n):
        act[i] += yaw[i] * c[YAW]
    _desaturate(act, yaw, lo, hi + (hi - lo) * YAW_HEADROOM, False)
    _desaturate(act, thrust_z, lo, hi, True)
    for i in range(n):
        act[i] = min(max(act[i], lo[i]), hi[i])
    allocated = (E @ act) * scale
    return act, allocated
