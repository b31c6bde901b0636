"""The rotors as they are, not as the airframe file says: command quantization and the
thrust / moment coefficient error. (The first-order speed lag is the integrator's own,
``motor_lag_s``, set from ``SIM_MOT_TAU``.)"""

from __future__ import annotations

import numpy as np

from quadpayload.firmware_params import ParamSet


def quantize_command(
    omega_cmd_rad_s: np.ndarray, omega_max_rad_s: float, steps: int, scale: float = 1.0
) -> np.ndarray:
    """The rotor-speed command after the ESC's command resolution: ``u = omega / omega_max``
    rounded to ``steps`` levels over [0, 1] (0: unchanged), times ``scale`` (the true rotors'
    speed at full command over ``omega_max``)."""
    if steps <= 0:
        return omega_cmd_rad_s if scale == 1.0 else omega_cmd_rad_s * scale
    # Python floats: 4 values per physics chunk, where numpy's per-call cost dominates.
    k = steps / omega_max_rad_s
    back = omega_max_rad_s * scale / steps
    return np.array([round(c * k) * back for c in omega_cmd_rad_s.tolist()])


def rotors_with_error(params: ParamSet, ct_error: float, km_error: float) -> ParamSet:
    """``params`` with every rotor's CT scaled by 1 + ct_error and KM by 1 + km_error (the
    simulated rotors against the airframe file)."""
    if ct_error == 0.0 and km_error == 0.0:
        return params
    n = int(params["CA_ROTOR_COUNT"])
    changes: dict[str, float] = {}
    for i in range(n):
        changes[f"CA_ROTOR{i}_CT"] = params[f"CA_ROTOR{i}_CT"] * (1.0 + ct_error)
        changes[f"CA_ROTOR{i}_KM"] = params[f"CA_ROTOR{i}_KM"] * (1.0 + km_error)
    return params.replace(**changes)
