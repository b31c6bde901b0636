"""The quad's drag: linear in its velocity relative to the air, as PX4's SIH simulator has it.

PX4 SIH (``src/modules/simulation/simulator_sih``) applies ``D = -SIH_KDV * V`` to the vehicle,
with ``V`` taken against the wind (``SIH_WIND_N``/``E``); ``SIM_DRAG_QUAD`` is that coefficient
here, N/(m/s). The force acts at the quad's centre (no moment) through
:attr:`quadpayload.sim.plant.hybrid.HybridIntegrator.quad_force_n` (the kernels' ``ext[3:6]``,
:mod:`quadpayload.sim.plant.kernels`). The payload's drag (quadratic, ``SIM_DRAG_PAY``) is the
wind model's.

SIH's default (1.0 N/(m/s)) is meant for its 1 kg generic quad. For a small multirotor the drag
that is linear in airspeed is mostly the rotors' momentum drag, which PX4's EKF2 models as an
acceleration ``-EKF2_MCOEF * V`` (default 0.15 1/s); on the shipped airframe's 0.6 kg (quad and
payload, what the rotors carry) that is 0.09 N/(m/s), the default here.

The presets of the coefficient live here, next to the model: ``ideal`` has none (the vehicle
of before), ``nominal`` and ``harsh`` the default (the airframe does not change with the air).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: The parameter (N/(m/s)).
PARAM = "SIM_DRAG_QUAD"
#: PX4 EKF2's EKF2_MCOEF default (propeller momentum drag), 1/s.
EKF2_MCOEF_DEFAULT = 0.15
#: The shipped airframe's quad and payload mass (QP_MASS_QUAD + QP_MASS_PAY), kg.
AIRFRAME_MASS_KG = 0.6
#: SIM_DRAG_QUAD's default: EKF2_MCOEF on that mass, N/(m/s).
DEFAULT_N_S_M = round(EKF2_MCOEF_DEFAULT * AIRFRAME_MASS_KG, 6)
#: ``--realism`` presets of :data:`PARAM`.
PRESETS: dict[str, float] = {"ideal": 0.0, "nominal": DEFAULT_N_S_M, "harsh": DEFAULT_N_S_M}


def quad_drag_force_n(
    coefficient_n_s_m: float, air_nwu_m_s: Sequence[float], quad_velocity_nwu_m_s: Sequence[float]
) -> tuple[float, float, float]:
    """Drag on the quad, world NWU, N: ``k (v_air - v_quad)``.

    A non-finite velocity gives no force (the integrator refuses non-finite input; the
    vehicle's own checks report the state).
    """
    k = float(coefficient_n_s_m)
    if len(air_nwu_m_s) != 3 or len(quad_velocity_nwu_m_s) != 3:
        raise ValueError("the air's and the quad's velocities must have 3 components each")
    f = tuple(
        k * (float(a) - float(v)) for a, v in zip(air_nwu_m_s, quad_velocity_nwu_m_s, strict=True)
    )
    if not all(math.isfinite(c) for c in f):
        return 0.0, 0.0, 0.0
    return f  # type: ignore[return-value]
