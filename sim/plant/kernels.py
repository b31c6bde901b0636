"""Compiled (numba) kernels of the plant: accelerations and fixed-step RK4.

Kept apart from :mod:`quadpayload.sim.plant.model` so the Python-facing API stays readable; these
functions take plain arrays only. numba was chosen over a hand-written C extension because it
compiles the generated straight-line code of :mod:`quadpayload.sim.plant._dynamics_generated` as it
is, with no build step and no compiler at install time, and caches the machine code on disk
(``cache=True``).

Status codes: 0 ok, 1 singular M(q) (cos beta = 0 or cos theta = 0), 2 non-finite state
after a step, 3 non-finite input.

External inputs ``ext``: the payload's force (world, 3), optionally followed by the air's
velocity (world, 3) and the quad's linear drag coefficient (1): the quad's drag
``k (v_air - v_Q)`` (:mod:`quadpayload.sim.plant.drag`) is evaluated at every stage from the
state's quad velocity and enters as the body force R^T F added to the rotors' wrench, which
is how the generated model's generalized forces take a force at the quad's centre. A 3-entry
``ext`` is the payload's force alone, as before.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.sim.plant import _dynamics_generated as gen
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    COORDINATES,
    DALPHA,
    DBETA,
    DXP,
    DYP,
    DZP,
    N_COORDINATES,
    PHI,
    PSI,
    RATES,
    THETA,
)

OK, SINGULAR, NONFINITE, NONFINITE_INPUT = 0, 1, 2, 3
SINGULAR_COS = 1e-9

_njit = numba.njit(cache=True, nogil=True)

mass_and_forces = _njit(gen.mass_and_forces)
energy = _njit(gen.energy)
hover_jacobians = _njit(gen.hover_jacobians)


@_njit
def _cholesky_solve(A, b, n):
    """Solve A y = b in place (b <- y) for symmetric positive definite A (n x n)."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s <= 0.0:
            return False
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / d
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= A[i, k] * b[k]
        b[i] = t / A[i, i]
    for i in range(n - 1, -1, -1):
        t = b[i]
        for k in range(i + 1, n):
            t -= A[k, i] * b[k]
        b[i] = t / A[i, i]
    return True


@_njit
def wrench_from_speeds(omega, mixer, wrench):
    """Body wrench (FLU, 6) from rotor speeds (model order) through the 6x4 mixer."""
    for r in range(6):
        acc = 0.0
        for i in range(4):
            acc += mixer[r, i] * omega[i] * omega[i]
        wrench[r] = acc


@_njit
def ext_at(ext, i):
    """Entry i of ``ext`` (payload force 0-2, air 3-5, drag coefficient 6); 0 beyond it."""
    return ext[i] if i < ext.shape[0] else 0.0


@_njit
def quad_force(ext, v0, v1, v2):
    """The drag on the quad's centre at its velocity (v0, v1, v2), world NWU, N:
    ``k (v_air - v)`` with the air's velocity in ext[3:6] and k in ext[6]; zero when ``ext``
    holds the payload's force only."""
    if ext.shape[0] < 7:
        return 0.0, 0.0, 0.0
    k = ext[6]
    return k * (ext[3] - v0), k * (ext[4] - v1), k * (ext[5] - v2)


@_njit
def taut_quad_velocity(x, lr):
    """The quad's velocity (world NWU) in the taut state x: v_P + Lr rho'(alpha, beta)."""
    sa, ca = math.sin(x[ALPHA]), math.cos(x[ALPHA])
    sb, cb = math.sin(x[BETA]), math.cos(x[BETA])
    da, db = x[DALPHA], x[DBETA]
    return (
        x[DXP] - lr * cb * db,
        x[DYP] + lr * (sa * cb * da + ca * sb * db),
        x[DZP] + lr * (ca * cb * da - sa * sb * db),
    )


@_njit
def add_quad_force(x, ext, p, wrench):
    """wrench[0:3] += R^T F: the quad's drag F (:func:`quad_force`, at the taut state x's quad
    velocity) as a body (FLU) force; nothing when ``ext`` holds the payload's force only."""
    if ext.shape[0] < 7:
        return
    v0, v1, v2 = taut_quad_velocity(x, p[2])
    f0, f1, f2 = quad_force(ext, v0, v1, v2)
    sf, cf = math.sin(x[PHI]), math.cos(x[PHI])
    st, ct = math.sin(x[THETA]), math.cos(x[THETA])
    sp, cp = math.sin(x[PSI]), math.cos(x[PSI])
    wrench[0] += cp * ct * f0 + sp * ct * f1 - st * f2
    wrench[1] += (cp * st * sf - sp * cf) * f0 + (sp * st * sf + cp * cf) * f1 + ct * sf * f2
    wrench[2] += (cp * st * cf + sp * sf) * f0 + (sp * st * cf - cp * sf) * f1 + ct * cf * f2


@_njit
def accelerations(x, wrench, ext, p, qdd, M11, M22):
    """q'' (8) at state x for a body wrench and payload force; returns a status code."""
    if abs(math.cos(x[BETA])) < SINGULAR_COS or abs(math.cos(x[THETA])) < SINGULAR_COS:
        return SINGULAR
    mass_and_forces(x, wrench, ext, p, M11, M22, qdd)
    b1 = qdd[0:5]
    b2 = qdd[5:8]
    if not _cholesky_solve(M11, b1, 5) or not _cholesky_solve(M22, b2, 3):
        return SINGULAR
    return OK


@_njit
def derivative(x, omega, mixer, ext, p, dx, wrench, qdd, M11, M22):
    """State derivative (paper order) into dx; returns a status code."""
    wrench_from_speeds(omega, mixer, wrench)
    add_quad_force(x, ext, p, wrench)
    status = accelerations(x, wrench, ext, p, qdd, M11, M22)
    for i in range(N_COORDINATES):
        dx[COORDINATES[i]] = x[RATES[i]]
        dx[RATES[i]] = qdd[i]
    return status


@_njit
def _all_finite(v):
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@_njit
def rk4_steps(x, omega_cmd, omega, mixer, ext, p, dt, n_steps, lag_tau, omega_max):
    """Advance x (in place) by n_steps fixed RK4 steps of dt seconds.

    ``omega_cmd`` is saturated to [0, omega_max]; a non-finite command or external force is
    refused (status 3) before anything moves. Rotor speeds ``omega`` (in place) follow the
    command through a first-order lag of time constant ``lag_tau`` (exact discrete update once
    per step; 0 means no lag) and are held constant within a step. Returns (status, steps_done).
    """
    if not (_all_finite(omega_cmd) and _all_finite(ext)):
        return NONFINITE_INPUT, 0
    cmd = np.empty(4)
    for i in range(4):
        cmd[i] = min(max(omega_cmd[i], 0.0), omega_max)
    n = 16
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    wrench = np.empty(6)
    qdd = np.empty(8)
    M11 = np.empty((5, 5))
    M22 = np.empty((3, 3))
    decay = math.exp(-dt / lag_tau) if lag_tau > 0.0 else 0.0
    for step in range(n_steps):
        for i in range(4):
            omega[i] = cmd[i] + (omega[i] - cmd[i]) * decay
        s = derivative(x, omega, mixer, ext, p, k1, wrench, qdd, M11, M22)
        if s != OK:
            return s, step
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        s = derivative(xt, omega, mixer, ext, p, k2, wrench, qdd, M11, M22)
        if s != OK:
            return s, step
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        s = derivative(xt, omega, mixer, ext, p, k3, wrench, qdd, M11, M22)
        if s != OK:
            return s, step
        for i in range(n):
            xt[i] = x[i] + dt * k3[i]
        s = derivative(xt, omega, mixer, ext, p, k4, wrench, qdd, M11, M22)
        if s != OK:
            return s, step
        finite = True
        for i in range(n):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if not math.isfinite(x[i]):
                finite = False
        if not finite:
            return NONFINITE, step
    return OK, n_steps


@_njit
def checked_accelerations(x, omega, ext, mixer, p):
    """q'' with input checks, allocating its own work space: returns (status, qdd).

    Status 3 means a non-finite input (state, rotor speeds or external force).
    """
    qdd = np.zeros(8)
    if not (_all_finite(x) and _all_finite(omega) and _all_finite(ext)):
        return NONFINITE_INPUT, qdd
    wrench = np.empty(6)
    wrench_from_speeds(omega, mixer, wrench)
    add_quad_force(x, ext, p, wrench)
    status = accelerations(x, wrench, ext, p, qdd, np.empty((5, 5)), np.empty((3, 3)))
    return status, qdd
