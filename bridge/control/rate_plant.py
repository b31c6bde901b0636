"""The plant seen through PX4's rate loop: body-rate setpoints and thrust in, the paper's state out.

A companion that sends SET_ATTITUDE_TARGET (body rates FRD + collective thrust) flies the
quad-with-payload with PX4's rate controller and allocator closed inside it. This module
holds the companion's linear model of that (its own model of PX4's loop, independent of the
simulated vehicle's code) at hover:

**Full model** (:func:`rate_loop_model`), inputs ``v = [p_sp, q_sp, r_sp (FRD, rad/s), T]``
(deviations from hover; T the normalized collective thrust), states:

==============  ====================================================================
paper x (16)    the paper's state (:mod:`sim.plant.state` order)
integ (3)       the rate integrators, normalized torque (roll, pitch, yaw)
accel_f (3)     the angular acceleration low-passed at ``IMU_DGYRO_CUTOFF`` (D term)
yaw_tq (1)      the yaw torque low-passed at ``MC_YAW_TQ_CUTOFF``
omega (4)       rotor speed deviations, model order, with the first-order rotor lag
                (absent when the lag is 0: the speeds follow the command at once)
==============  ====================================================================

The rate loop is modelled in continuous time (PX4 runs it at ``IMU_GYRO_RATEMAX``, 400 Hz
by default, well above the loop's bandwidth); the allocator is linear (no saturation,
airmode off changes nothing inside the limits); the thrust curve enters through its slope at
hover.

**Design model** (:func:`design_model`): the 19-state tracking model of eq. (10) with the same
states as the motor-level design, so :func:`bridge.control.synthesis.synthesize` runs on it
unchanged: each axis's closed rate loop is replaced by the first-order lag with the same
first moment (``tau = -G'(0) / G(0)`` of the full model's rate response G), and the thrust
input acts on the translational rows through the allocator and thrust curve. The design is
then certified on the **full** model (:func:`certify`): closed loop Hurwitz, H2 and H-infinity
norms with the design's weights, loop-at-a-time gain and phase margins at the four setpoint
inputs.

Design inputs are scaled to one unit each: ``v_design = [p, q, r (rad/s), T / THRUST_UNIT]``,
so one input bound and one input weight fit all four.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadpayload.firmware_params import Airframe, RateLoopParams
from quadpayload.sim.plant.state import (
    EULER_RATES,
    N_STATES,
    P_FLIP,
    PAYLOAD_POSITION,
    STATE_NAMES,
)

#: The thrust input of the design model is T / THRUST_UNIT (one design unit = 0.1 of full
#: collective thrust), so all four design inputs have magnitudes of order 1.
THRUST_UNIT = 0.1
INPUT_NAMES: tuple[str, ...] = ("p_sp", "q_sp", "r_sp", "thrust")
#: The rate loop's states: the Euler rates (body rates at hover) and the inner states; the
#: positions, velocities, cable and angles do not act on the body rates at hover.
_ROTATIONAL_PLANT = EULER_RATES
#: Normalized-mix axes (PX4 order).
_ROLL, _PITCH, _YAW, _TZ = 0, 1, 2, 5


def px4_normalized_mix(airframe: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """PX4's normalized allocation matrix (4 x 6, PX4 motor order) and its axis scale.

    The companion's own statement of PX4's allocator (effectiveness of ``CA_ROTOR{n}``:
    thrust ``CT a``, moment ``CT (r x a) - CT KM a`` with a = (0, 0, -1); pseudo-inverse;
    roll and pitch scaled together, yaw by its largest entry, thrust by the mean row norm).
    Physical torque / thrust = normalized / scale.
    """
    axis = np.array([0.0, 0.0, -1.0])
    E = np.zeros((6, len(airframe.rotors)))
    for n, rotor in enumerate(airframe.rotors):
        r = np.asarray(rotor.position_frd_m, dtype=float)
        E[:3, n] = rotor.thrust_coef_n * (np.cross(r, axis) - rotor.moment_ratio_m * axis)
        E[3:, n] = rotor.thrust_coef_n * axis
    mix = np.linalg.pinv(E)
    m = mix.shape[0]
    scale = np.ones(6)
    scale[[_ROLL, _PITCH]] = math.sqrt(
        max(np.sum(mix[:, _ROLL] ** 2), np.sum(mix[:, _PITCH] ** 2)) / (m / 2.0)
    )
    scale[_YAW] = float(np.max(mix[:, _YAW]))
    scale[3:] = float(np.mean(np.linalg.norm(mix[:, 3:], axis=1)))
    return mix / scale[None, :], scale


def thrust_curve_slope(u: np.ndarray, factor: float) -> np.ndarray:
    """du/dt of the thrust curve t = f u^2 + (1 - f) u at motor output u."""
    return 1.0 / (2.0 * factor * np.asarray(u, dtype=float) + (1.0 - factor))


@dataclass(frozen=True)
class RateLoopModel:
    """The full linear model of the plant through PX4's rate loop (module docstring).

    Attributes
    ----------
    A, B
        ``z' = A z + B v`` (v = [p_sp, q_sp, r_sp (FRD, rad/s), T]), deviations from hover.
    state_names
        Names of the states of z.
    hover_thrust
        T at hover (normalized collective thrust).
    hover_rad_s
        Hover rotor speeds (model order), rad/s.
    motor_tau_s
        The rotor lag modelled, s.
    rates
        The rate-loop parameters.
    """

    A: np.ndarray
    B: np.ndarray
    state_names: tuple[str, ...]
    hover_thrust: float
    hover_rad_s: np.ndarray
    motor_tau_s: float
    rates: RateLoopParams = field(repr=False)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def rate_response(self, axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, b, c) of the rate loop of one axis: setpoint -> FRD body rate (SISO).

        Only the rotational states: the rates do not depend on the positions, angles or the
        cable at hover.
        """
        keep = list(_ROTATIONAL_PLANT) + list(range(N_STATES, self.n))
        A = self.A[np.ix_(keep, keep)]
        b = self.B[keep, axis]
        c = np.zeros(len(keep))
        c[keep.index(EULER_RATES[axis])] = P_FLIP[axis]
        return A, b, c

    def rate_time_constants_s(self) -> np.ndarray:
        """Each axis's equivalent first-order time constant: when its rate step response
        first reaches 1 - 1/e of the setpoint (s).

        The closed rate loop has integral action, so its first moment is zero and cannot
        serve; the 63 % time is what a first-order lag of the same speed shows.
        """
        import scipy.linalg as sla

        out = np.empty(3)
        for axis in range(3):
            A, b, c = self.rate_response(axis)
            dt = 5e-4
            M = sla.expm(np.block([[A, b[:, None]], [np.zeros((1, A.shape[0] + 1))]]) * dt)
            Phi, gam = M[:-1, :-1], M[:-1, -1]
            z = np.zeros(A.shape[0])
            target = 1.0 - math.exp(-1.0)
            prev = 0.0
            for k in range(1, 40_000):
                z = Phi @ z + gam
                y = float(c @ z)
                if y >= target:
                    out[axis] = dt * (k - 1 + (target - prev) / (y - prev))
                    break
                prev = y
            else:
                raise ValueError(f"the rate loop of axis {axis} does not reach 63 % in 20 s")
        return out


def rate_loop_model(
    airframe: Airframe, rates: RateLoopParams, motor_tau_s: float = 0.0
) -> RateLoopModel:
    """Linearize the quad-with-payload at hover with PX4's rate loop closed around it."""
    from quadpayload.sim.plant.model import Plant, linearize

    if not (math.isfinite(motor_tau_s) and motor_tau_s >= 0):
        raise ValueError(f"motor_tau_s must be >= 0, got {motor_tau_s!r}")
    lin = linearize(Plant.from_airframe(airframe))
    A16, B16, omega0 = lin.A, lin.B, np.asarray(lin.u0, dtype=float)
    mix, _ = px4_normalized_mix(airframe)
    order = list(airframe.model_order)
    mix_m = mix[order, :]  # model rotor order
    f = rates.thrust_model_factor
    u0 = omega0 / airframe.omega_max_rad_s
    slope = airframe.omega_max_rad_s * thrust_curve_slope(u0, f)  # d omega_cmd / d t
    t0 = f * u0**2 + (1.0 - f) * u0
    yaw_filter = rates.yaw_torque_cutoff_hz > 0
    d_filter = rates.dgyro_cutoff_hz > 0
    lag = motor_tau_s > 0
    if not d_filter and not lag and np.any(rates.gain_d > 0):
        raise ValueError(
            "the D term needs IMU_DGYRO_CUTOFF > 0 or a rotor lag (else it is an algebraic loop)"
        )
    names = list(STATE_NAMES) + ["integ_roll", "integ_pitch", "integ_yaw"]
    if d_filter:
        names += ["accel_roll", "accel_pitch", "accel_yaw"]
    if yaw_filter:
        names += ["yaw_torque"]
    if lag:
        names += [f"omega{j + 1}" for j in range(4)]
    n = len(names)
    ix = {s: i for i, s in enumerate(names)}
    S = np.zeros((3, n))  # FRD body rates of z
    for a in range(3):
        S[a, EULER_RATES[a]] = P_FLIP[a]
    I_int = np.zeros((3, n))
    I_int[range(3), [ix["integ_roll"], ix["integ_pitch"], ix["integ_yaw"]]] = 1.0
    Sv = np.hstack([np.eye(3), np.zeros((3, 1))])  # the rate setpoints of v
    Tv = np.array([[0.0, 0.0, 0.0, 1.0]])  # the thrust of v
    Kp, Ki, Kd = np.diag(rates.gain_p), np.diag(rates.gain_i), np.diag(rates.gain_d)
    Kff = np.diag(rates.ff)
    # Raw torque tau = Kp (sp - w) + integ - Kd a_f + Kff sp, as C z + D v (a_f added below).
    Ct = -Kp @ S + I_int
    Dt = (Kp + Kff) @ Sv
    if d_filter:
        Af = np.zeros((3, n))
        Af[range(3), [ix["accel_roll"], ix["accel_pitch"], ix["accel_yaw"]]] = 1.0
        Ct = Ct - Kd @ Af
    C_tau, D_tau = Ct.copy(), Dt.copy()  # torque into the allocator
    if yaw_filter:
        C_tau[2] = 0.0
        C_tau[2, ix["yaw_torque"]] = 1.0
        D_tau[2] = 0.0
    # Rotor-speed command deviation (model order): slope * (mix tau - mix_Tz T).
    G = slope[:, None] * mix_m[:, :3]
    C_cmd = G @ C_tau
    D_cmd = G @ D_tau - (slope * mix_m[:, _TZ])[:, None] @ Tv
    A = np.zeros((n, n))
    B = np.zeros((n, 4))
    if lag:
        om = [ix[f"omega{j + 1}"] for j in range(4)]
        C_om = np.zeros((4, n))
        C_om[range(4), om] = 1.0
        D_om = np.zeros((4, 4))
        A[om] = (C_cmd - C_om) / motor_tau_s
        B[om] = D_cmd / motor_tau_s
    else:
        C_om, D_om = C_cmd, D_cmd
    A[:N_STATES, :N_STATES] += A16
    A[:N_STATES] += B16 @ C_om
    B[:N_STATES] += B16 @ D_om
    # Integrators: integ' = Ki (sp - w).
    ii = [ix["integ_roll"], ix["integ_pitch"], ix["integ_yaw"]]
    A[ii] += -Ki @ S
    B[ii] += Ki @ Sv
    if d_filter:
        wd = 2.0 * math.pi * rates.dgyro_cutoff_hz
        ai = [ix["accel_roll"], ix["accel_pitch"], ix["accel_yaw"]]
        # a_f' = wd (w' - a_f), w' = S z' (rows of the paper state only).
        A[ai] += wd * (S @ A - Af)
        B[ai] += wd * (S @ B)
    if yaw_filter:
        wy = 2.0 * math.pi * rates.yaw_torque_cutoff_hz
        yi = ix["yaw_torque"]
        A[yi] += wy * Ct[2]
        A[yi, yi] -= wy
        B[yi] += wy * Dt[2]
    return RateLoopModel(A, B, tuple(names), float(np.mean(t0)), omega0, float(motor_tau_s),
                         rates)  # fmt: skip


def design_model(full: RateLoopModel) -> Any:
    """The 19-state tracking model (eq. 10) of the rates plant, for ``synthesize(model=...)``.

    Each axis's rate loop becomes ``w' = (w_sp - w) / tau`` with tau its first moment
    (:meth:`RateLoopModel.rate_time_constants_s`); the thrust input (in units of
    ``THRUST_UNIT``) acts on the paper state as the full model's allocator and rotors do at
    DC. Inputs: ``[p_sp, q_sp, r_sp (FRD, rad/s), T / THRUST_UNIT]``.
    """
    from quadpayload.bridge.control.tracking import extended_from_linear

    A16 = full.A[:N_STATES, :N_STATES].copy()
    tau = full.rate_time_constants_s()
    B = np.zeros((N_STATES, 4))
    # Thrust: the paper state's response per unit T with the inner states at their DC
    # values (rotor speeds settled), attitude rows excluded (handled below).
    B[:, 3] = _dc_thrust_column(full) * THRUST_UNIT
    for axis, row in enumerate(EULER_RATES):
        A16[row] = 0.0
        B[row] = 0.0
        # paper rate = P_FLIP * FRD rate; FRD rate' = (sp - FRD rate) / tau.
        A16[row, row] = -1.0 / tau[axis]
        B[row, axis] = P_FLIP[axis] / tau[axis]
    return extended_from_linear(A16, B, np.zeros(4))


def _dc_thrust_column(full: RateLoopModel) -> np.ndarray:
    """d(paper state)'/dT through rotors at steady state (no torque: symmetric frame)."""
    n = full.n
    inner = list(range(N_STATES, n))
    # Steady inner states for a unit thrust step with the paper state held: solve the inner
    # rows (integrators aside: no rate error, they stay).
    rows = [i for i in inner if not full.state_names[i].startswith("integ")]
    z = np.zeros(n)
    if rows:
        z[rows] = np.linalg.solve(full.A[np.ix_(rows, rows)], -full.B[rows, 3])
    col = full.A[:N_STATES] @ z + full.B[:N_STATES, 3]
    col[list(EULER_RATES)] = 0.0
    return col


def extend_full(full: RateLoopModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Error dynamics of the full model with the payload-position integrals appended.

    Returns ``(Abar, Bbar, Csel)``: ``ebar' = Abar ebar - Bbar dv`` for the error
    ``[x_d - x (16); 0 - inner; integral of the position error (3)]`` and ``Csel`` picking
    the 19 tracking states a design's K acts on. ``dv`` is in design units.
    """
    n = full.n
    Bv = full.B @ np.diag([1.0, 1.0, 1.0, THRUST_UNIT])
    Abar = np.zeros((n + 3, n + 3))
    Abar[:n, :n] = full.A
    Abar[n + np.arange(3), list(PAYLOAD_POSITION)] = 1.0
    Bbar = np.vstack([Bv, np.zeros((3, 4))])
    Csel = np.zeros((N_STATES + 3, n + 3))
    Csel[np.arange(N_STATES), np.arange(N_STATES)] = 1.0
    Csel[N_STATES + np.arange(3), n + np.arange(3)] = 1.0
    return Abar, Bbar, Csel


def loop_margins(
    Abar: np.ndarray, Bbar: np.ndarray, KC: np.ndarray, omegas_rad_s: np.ndarray | None = None
) -> list[dict[str, float]]:
    """Loop-at-a-time margins at each input of ``ebar' = Abar ebar - Bbar KC ebar``.

    Input i is broken with the other loops closed: ``L_i(jw) = KC_i (jw I - A_i)^-1 Bbar_i``
    with ``A_i = Abar - sum_{j != i} Bbar_j KC_j`` (negative feedback). Returns per input the
    gain margins (factor, upward and downward; inf / 0 where the Nyquist curve never crosses
    the negative real axis on that side), the phase margin (deg; inf without a crossover)
    and ``min |1 + L_i|`` over the frequencies (the inverse of the peak sensitivity).
    """
    w = np.logspace(-3, 4, 1400) if omegas_rad_s is None else np.asarray(omegas_rad_s, float)
    out = []
    m = Bbar.shape[1]
    for i in range(m):
        others = [j for j in range(m) if j != i]
        Ai = Abar - Bbar[:, others] @ KC[others]
        n = Ai.shape[0]
        L = np.empty(w.size, dtype=complex)
        for k in range(0, w.size, 500):  # batched solves, bounded memory
            wk = w[k : k + 500]
            M = 1j * wk[:, None, None] * np.eye(n)[None] - Ai[None]
            rhs = np.broadcast_to(Bbar[:, i].astype(complex), (wk.size, n))[..., None]
            L[k : k + 500] = np.linalg.solve(M, rhs)[..., 0] @ KC[i]
        out.append(_margins(L))
    return out


def _margins(L: np.ndarray) -> dict[str, float]:
    gm_up, gm_down = math.inf, 0.0
    im = L.imag
    for k in np.flatnonzero(np.signbit(im[:-1]) != np.signbit(im[1:])):
        frac = im[k] / (im[k] - im[k + 1])
        re = L[k].real + frac * (L[k + 1].real - L[k].real)
        if re < 0:
            g = -1.0 / re
            if g > 1:
                gm_up = min(gm_up, g)
            else:
                gm_down = max(gm_down, g)
    mag = np.abs(L)
    pm = math.inf
    for k in np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) <= 0):
        if mag[k] == mag[k + 1]:
            continue
        frac = (1.0 - mag[k]) / (mag[k + 1] - mag[k])
        z = L[k] + frac * (L[k + 1] - L[k])
        pm = min(pm, 180.0 - abs(math.degrees(math.atan2(z.imag, z.real))))
    return {
        "gain_margin_up": float(gm_up),
        "gain_margin_down": float(gm_down),
        "phase_margin_deg": float(pm),
        "min_return_difference": float(np.min(np.abs(1.0 + L))),
    }
