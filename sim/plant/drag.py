"""The quad's drag: linear in its velocity relative to the air, as PX4's SIH simulator has it.

PX4 SIH (``src/modules/simulation/simulator_sih``) applies ``D = -SIH_KDV * V`` to the vehicle,
with ``V`` taken against the wind (``SIH_WIND_N``/``E``); ``SIM_DRAG_QUAD`` is that coefficient
here, N/(m/s). The force ``k (v_air - v_Q)`` acts at the quad's centre (no moment); the
integrator evaluates it at every stage from the state's quad velocity
(:attr:`quadpayload.sim.plant.hybrid.HybridIntegrator.quad_drag_n_s_m` and ``air_nwu_m_s``;
:func:`quadpayload.sim.plant.kernels.quad_force`), so in calm air or a steady wind its inputs
do not change and nothing is recomputed outside the kernels. The payload's drag (quadratic,
``SIM_DRAG_PAY``) is the wind model's.

SIH's default (1.0 N/(m/s)) is meant for its 1 kg generic quad. For a small multirotor the drag
that is linear in airspeed is mostly the rotors' momentum drag, which PX4's EKF2 models as an
acceleration ``-EKF2_MCOEF * V`` (default 0.15 1/s); on the shipped airframe's 0.6 kg (quad and
payload, what the rotors carry) that is 0.09 N/(m/s), the default here.

The presets of the coefficient live here, next to the model: ``ideal`` and ``nominal`` have
none, ``harsh`` the EKF2 default. Nominal air is calm and the payload's drag is off there too
(``SIM_DRAG_PAY`` 0): the designs' model has no drag, and with this one the robust mixed step
overshoots about 6 % and ends 6.4 cm off after 10.5 s, the mixed star tracks 9.15 cm RMS
(1.37 cm without), measured 2026-12-17 on the truth. Drag in the design model is the fix.
"""

from __future__ import annotations

#: The parameter (N/(m/s)).
PARAM = "SIM_DRAG_QUAD"
#: PX4 EKF2's EKF2_MCOEF default (propeller momentum drag), 1/s.
EKF2_MCOEF_DEFAULT = 0.15
#: The shipped airframe's quad and payload mass (QP_MASS_QUAD + QP_MASS_PAY), kg.
AIRFRAME_MASS_KG = 0.6
#: EKF2_MCOEF on that mass, N/(m/s): the ``harsh`` preset.
EKF2_DRAG_N_S_M = round(EKF2_MCOEF_DEFAULT * AIRFRAME_MASS_KG, 6)
#: SIM_DRAG_QUAD's default (``nominal``), N/(m/s).
DEFAULT_N_S_M = 0.0
#: ``--realism`` presets of :data:`PARAM`.
PRESETS: dict[str, float] = {"ideal": 0.0, "nominal": DEFAULT_N_S_M, "harsh": EKF2_DRAG_N_S_M}
