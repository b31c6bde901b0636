"""PX4's multirotor mixing convention: what a normalized thrust and torque setpoint means.

With OffboardControlMode ``thrust_and_torque`` a companion writes VehicleThrustSetpoint and
VehicleTorqueSetpoint in PX4's *normalized* units, and PX4's control allocator turns them
into motor thrusts. Written from PX4's control allocator (``ActuatorEffectivenessRotors``,
``ControlAllocationPseudoInverse``), not copied:

- **effectiveness** E (6 x n, PX4 motor order): rotor i, at r_i (FRD) with its thrust along
  a = (0, 0, -1), contributes the moment ``CT_i (r_i x a) - CT_i KM_i a`` and the force
  ``CT_i a`` per unit of relative thrust;
- **mix**: the pseudo-inverse of E, its columns divided by PX4's normalization scale (roll and
  pitch: ``sqrt(max(|col_roll|^2, |col_pitch|^2) / (n / 2))``; yaw: the largest entry of its
  column; thrust: the mean norm of the rotors' thrust rows); entries below 1e-3 are zeroed;
- so a normalized setpoint c gives relative thrusts ``t = mix c``, and relative thrusts t
  correspond to ``c = scale * (E t)`` (exact for four rotors, whose E has rank 4).

Shared by the bridge (thrusts -> setpoints) and the simulated vehicle (setpoints ->
thrusts). PX4's allocator also desaturates (airmode off: thrust first); the vehicle here
clips to [0, 1] instead, which equals PX4's result whenever no motor saturates.
"""

from __future__ import annotations

import math

import numpy as np

from quadpayload.firmware_params import Airframe

#: PX4's control axes: roll, pitch, yaw torque, then thrust x, y, z (FRD).
N_AXES = 6
_MIX_ZERO = 1e-3
_EPS = 1.1920929e-07  # FLT_EPSILON


def effectiveness(airframe: Airframe) -> np.ndarray:
    """E (6 x n): [torque FRD (N m); thrust FRD (N)] per unit relative thrust, PX4 order."""
    axis = np.array([0.0, 0.0, -1.0])
    cols = []
    for rotor in airframe.rotors:
        r = np.asarray(rotor.position_frd_m, dtype=float)
        ct, km = float(rotor.thrust_coef_n), float(rotor.moment_ratio_m)
        cols.append(np.concatenate([ct * np.cross(r, axis) - ct * km * axis, ct * axis]))
    return np.array(cols).T


def normalized_mix(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mix n x 6, scale 6): PX4's normalized pseudo-inverse of ``e`` and its scale
    (normalized setpoint = scale * physical)."""
    mix = np.linalg.pinv(e)
    n = e.shape[1]
    scale = np.ones(N_AXES)
    rp = math.sqrt(max(float(mix[:, 0] @ mix[:, 0]), float(mix[:, 1] @ mix[:, 1])) / (n / 2.0))
    scale[0] = scale[1] = rp
    scale[2] = float(np.max(mix[:, 2]))
    norms = np.linalg.norm(mix[:, 3:], axis=1)
    if np.count_nonzero(norms > _EPS):
        scale[3:] = float(np.sum(norms) / np.count_nonzero(norms > _EPS))
    for k in range(N_AXES):
        if scale[k] > _EPS:
            mix[:, k] /= scale[k]
        else:
            scale[k] = 1.0
    mix[np.abs(mix) < _MIX_ZERO] = 0.0
    return mix, scale


def setpoints_from_thrusts(
    thrusts: np.ndarray, airframe: Airframe
) -> tuple[np.ndarray, np.ndarray]:
    """(torque xyz, thrust xyz) normalized setpoints for relative motor thrusts (PX4 order)."""
    e = effectiveness(airframe)
    _, scale = normalized_mix(e)
    c = scale * (e @ np.asarray(thrusts, dtype=float))
    return c[:3], c[3:]


def thrusts_from_setpoints(torque: np.ndarray, thrust: np.ndarray, mix: np.ndarray) -> np.ndarray:
    """Relative motor thrusts (PX4 order, clipped to [0, 1]) for normalized setpoints."""
    c = np.concatenate([np.asarray(torque, dtype=float), np.asarray(thrust, dtype=float)])
    return np.clip(mix @ c, 0.0, 1.0)
