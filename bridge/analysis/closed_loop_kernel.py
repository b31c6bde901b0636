"""The closed loop of :func:`quadpayload.bridge.analysis.closed_loop.simulate` as one compiled
(numba) loop, for runs the law reads the true state in (campaigns).

Same arithmetic, same calls: the law's kernel (:func:`quadpayload.bridge.control.law.law_step`,
what :meth:`TrackingLaw.update` runs), the plant's RK4 kernel
(:func:`quadpayload.sim.plant.kernels.rk4_steps`, what the integrators run), the same zero-order
hold, saturation, input noise (drawn up front: numpy's generator gives the same numbers) and
loop delay. What it saves is the Python around them, about two thirds of a run's time.

It flies the taut cable and checks the tension after every physics step; it stops and reports
when the tension comes near zero (the hybrid plant would then go slack), when the plant or the
law refuses a state, or at the envelope. The caller flies the run again on the Python path
for anything but the envelope, so the result is always the Python path's.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.bridge.control.augmented_law import extra_feedforward, observer_step
from quadpayload.bridge.control.law import LAW_OK, law_step
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.cable_kernels import taut_tension
from quadpayload.sim.plant.state import PHI, THETA, XP, YP, ZP

#: Status codes of :func:`run`.
DONE, STOP_TILT, STOP_ERROR, NEAR_SLACK, LAW_FAILED, PLANT_FAILED = 0, 1, 2, 3, 4, 5


#: Rows of the law's scratch state (:func:`law_update`): the augmented law's rotor observer,
#: delay states, last feed-forward and correction, rotor error, extra feed-forward, and the
#: feed-forward the inner law gets.
A_OMEGA_HAT, A_XI, A_UD_LAST, A_DU_APPLIED, A_EW, A_EXTRA, A_UD_LAW = range(7)
#: :func:`plant_period`'s outcomes besides 0 (the period flown).
PERIOD_PLANT_FAILED, PERIOD_NEAR_SLACK = 1, 2
#: :func:`outside_envelope`'s outcomes besides 0 (inside).
ENVELOPE_TILT, ENVELOPE_ERROR = 1, 2


@numba.njit(cache=True, nogil=True)
def law_update(
    K, x, x_d, u_d, offset, integral, dt, lo, hi, engaging, augmented, Kw, Kxi, phi, phi_dt,
    has_rotors, aug, ebar, du, u, out_ebar, out_du, out_sat, out_cmd,
):  # fmt: skip
    """One update of ``TrackingLaw.update`` or, with ``augmented``, ``AugmentedLaw.update``
    (its rotor observer and delay states in ``aug``, rows A_*; ``engaging``: the first
    update, which starts the observer at the feed-forward): the row's ebar, correction,
    saturation and command into the out_* rows. False if the law refuses the state or the
    period is not the one ``phi`` was made for (the caller's Python path then says why)."""
    ud_law = aug[A_UD_LAW]
    for i in range(4):
        ud_law[i] = u_d[i]
    if augmented:
        omega_hat, xi = aug[A_OMEGA_HAT], aug[A_XI]
        if engaging:
            for i in range(4):
                omega_hat[i] = u_d[i]
                xi[i] = 0.0
        elif dt > 0.0:
            if abs(dt - phi_dt) > 1e-12:
                return False
            observer_step(phi, omega_hat, xi, aug[A_UD_LAST], aug[A_DU_APPLIED])
        ew, extra = aug[A_EW], aug[A_EXTRA]
        for i in range(4):
            ew[i] = u_d[i] - omega_hat[i] if has_rotors else 0.0
        extra_feedforward(Kw, Kxi, ew, xi, extra)
        for i in range(4):
            ud_law[i] = u_d[i] + extra[i]
    status, _ = law_step(K, x, x_d, ud_law, offset, integral, dt, lo, hi, ebar, du, u)
    if status != LAW_OK:
        return False
    for i in range(19):
        out_ebar[i] = ebar[i]
    for i in range(4):
        out_du[i] = u[i] - u_d[i] if augmented else du[i]
        out_sat[i] = u[i] > hi or u[i] < lo
        c = min(max(u[i], lo), hi)
        out_cmd[i] = c
        aug[A_DU_APPLIED, i] = c - u_d[i]
        aug[A_UD_LAST, i] = u_d[i]
    return True


@numba.njit(cache=True, nogil=True)
def outside_envelope(x, x_d, cos_max_tilt, max_error2):
    """0 inside the envelope, ENVELOPE_TILT or ENVELOPE_ERROR (``Envelope.__call__``)."""
    if math.cos(x[PHI]) * math.cos(x[THETA]) < cos_max_tilt:
        return ENVELOPE_TILT
    e2 = (x[XP] - x_d[XP]) ** 2 + (x[YP] - x_d[YP]) ** 2 + (x[ZP] - x_d[ZP]) ** 2
    if e2 > max_error2:
        return ENVELOPE_ERROR
    return 0


@numba.njit(cache=True, nogil=True)
def plant_period(
    k, x, omega, sent, first, substeps, delay, mixer, ext, p, dt_p, lag_tau, omega_max,
    tension_min,
):  # fmt: skip
    """The plant over control period ``k`` (in place): the commands of ``sent`` through the
    loop ``delay`` (physics steps; ``first`` before the first arrives), the tension checked
    after every step. 0, PERIOD_PLANT_FAILED or PERIOD_NEAR_SLACK."""
    for s in range(k * substeps, (k + 1) * substeps):
        j = (s - delay) // substeps
        cmd = sent[j] if j >= 0 else first
        status, _ = kernels.rk4_steps(x, cmd, omega, mixer, ext, p, dt_p, 1, lag_tau, omega_max)
        if status != kernels.OK:
            return PERIOD_PLANT_FAILED
        status, tension = taut_tension(x, omega, mixer, ext, p)
        if status != kernels.OK or tension < tension_min:
            return PERIOD_NEAR_SLACK
    return 0


@numba.njit(cache=True, nogil=True)
def run(
    K, x, omega, x_d, u_d, t, noise, use_noise, mixer, ext, p, dt_p, substeps, delay, lag_tau,
    omega_max, lo, hi, max_dt, cos_max_tilt, max_error2, tension_min,
    augmented, Kw, Kxi, phi, phi_dt, has_rotors,
    out_x, out_cmd, out_applied, out_du, out_ebar, out_sat,
):  # fmt: skip
    """Fly the closed loop; fill the out_* arrays row by row. Returns (status, rows filled).

    x and omega are advanced in place. ``delay`` is in physics steps; the command of update j
    reaches the rotors at physics step j * substeps + delay, the initial rotor speeds hold
    before the first one arrives (as ``simulate`` does). ``augmented``: the law is an
    :class:`~quadpayload.bridge.control.augmented_law.AugmentedLaw` on its rotor observer
    (``K`` its ebar part, ``Kw``, ``Kxi`` its rotor and delay gains, ``phi`` the observer's
    transition over ``phi_dt``, ``has_rotors`` whether it feeds back rotor speeds).
    """
    n = t.shape[0]
    integral = np.zeros(3)
    offset = np.zeros(4)
    ebar = np.empty(19)
    du = np.empty(4)
    u = np.empty(4)
    sent = np.empty((n, 4))
    first = np.empty(4)
    for i in range(4):
        first[i] = min(max(u_d[0, i], 0.0), omega_max)
    t_last = t[0]
    aug = np.zeros((7, 4))
    for k in range(n):
        out_x[k] = x
        dt = min(t[k] - t_last, max_dt)
        if not law_update(K, x, x_d[k], u_d[k], offset, integral, dt, lo, hi, k == 0, augmented,
                          Kw, Kxi, phi, phi_dt, has_rotors, aug, ebar, du, u, out_ebar[k],
                          out_du[k], out_sat[k], out_cmd[k]):  # fmt: skip
            return LAW_FAILED, k
        t_last = t[k]
        for i in range(4):
            c = out_cmd[k, i]
            if use_noise:
                c = c + noise[k, i]
            sent[k, i] = min(max(c, 0.0), omega_max)
        for i in range(4):
            out_applied[k, i] = sent[k, i]
        if k == n - 1:
            break
        outside = outside_envelope(x, x_d[k], cos_max_tilt, max_error2)
        if outside:
            return (STOP_TILT if outside == ENVELOPE_TILT else STOP_ERROR), k + 1
        status = plant_period(k, x, omega, sent, first, substeps, delay, mixer, ext, p, dt_p,
                              lag_tau, omega_max, tension_min)  # fmt: skip
        if status:
            return (PLANT_FAILED if status == PERIOD_PLANT_FAILED else NEAR_SLACK), k + 1
    return DONE, n
