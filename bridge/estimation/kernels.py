"""Compiled (numba) kernels of the payload-state EKF: prediction and measurement updates.

Plain arrays only, like :mod:`sim.kernels` whose plant derivative they reuse, so the filter
predicts with exactly the model the controller was designed on. Jacobians are forward finite
differences of the compiled functions (the dynamics have no closed-form Jacobian away from
hover): 16 more evaluations of the straight-line model code, reusing the one RK4 needs anyway.
Their truncation error (about 1e-6 relative) is far below what the covariance needs.

Measurement kinds (paper frame, SI units; see :mod:`.measurements` for the Python side):

==========  ====  ===========================================================================
kind        size  h(x, omega)
==========  ====  ===========================================================================
QUAD_POS      3   quad position p_P + L rho, plus the reported position's bias (NWU, m)
QUAD_VEL      3   quad velocity v_P + L rho' (NWU, m/s)
ATTITUDE      3   Euler angles (phi, theta, psi) (rad; innovations wrapped to [-pi, pi))
BODY_RATES    3   body rates W(phi, theta) eta' (FLU, rad/s)
CABLE         2   encoder angles (angle_x, angle_y) of d = R^T (-rho) in FRD, plus the
                  encoder's mounting offsets (filter states OFFSET_X, OFFSET_Y) (rad)
ACCEL         3   specific force of the quad R^T (a_Q + g e3) (FLU, m/s^2)
==========  ====  ===========================================================================

Status codes: 0 ok (fused), 1 gated (innovation beyond the chi-square bound, not fused),
2 singular (model or innovation covariance), 3 non-finite result (nothing changed).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.sim.plant import kernels as plant_kernels
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    DALPHA,
    DBETA,
    DPHI,
    DPSI,
    DTHETA,
    DXP,
    DYP,
    DZP,
    N_STATES,
    PHI,
    PSI,
    THETA,
    XP,
    YP,
    ZP,
)

QUAD_POS, QUAD_VEL, ATTITUDE, BODY_RATES, CABLE, ACCEL = 0, 1, 2, 3, 4, 5
KIND_SIZES = (3, 3, 3, 3, 2, 3)
KIND_SIZES_ARRAY = np.array(KIND_SIZES, dtype=np.int64)
FUSED, GATED, SINGULAR, NONFINITE = 0, 1, 2, 3

N = N_STATES
#: The filter's state: the plant's 16, then the cable encoder's mounting offsets (angle_x,
#: angle_y; rad), constant unknowns that every encoder reading carries, then the bias of the
#: quad position the autopilot reports (NWU, m), a random walk (PX4's estimate drifts).
OFFSET_X, OFFSET_Y = N, N + 1
BIAS_X, BIAS_Y, BIAS_Z = N + 2, N + 3, N + 4
NF = N + 5
#: Entries of the plant's parameter vector (:class:`~quadpayload.sim.plant.model.Plant`).
_LR, _G = 2, 3
_njit = numba.njit(cache=True, nogil=True)


@_njit
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@_njit
def _derivative(x, omega, mixer, p, dx):
    """x' of the filter state (the plant's; constant offsets beyond it)."""
    ext = np.zeros(3)
    for i in range(N, x.shape[0]):
        dx[i] = 0.0
    return plant_kernels.derivative(
        x, omega, mixer, ext, p, dx, np.empty(6), np.empty(8), np.empty((5, 5)), np.empty((3, 3))
    )


@_njit
def _rotation(phi, theta, psi, R):
    """R = Rz(psi) Ry(theta) Rx(phi): body FLU -> world NWU."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf


@_njit
def measure(kind, x, omega, mixer, p, out):
    """h(x, omega) of ``kind`` into ``out``; returns a plant status code (0 ok)."""
    L = p[_LR]
    a, da, b, db = x[ALPHA], x[DALPHA], x[BETA], x[DBETA]
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    if kind == QUAD_POS:
        out[0] = x[XP] - L * sb
        out[1] = x[YP] - L * ca * cb
        out[2] = x[ZP] + L * sa * cb
        if x.shape[0] > BIAS_Z:
            out[0] += x[BIAS_X]
            out[1] += x[BIAS_Y]
            out[2] += x[BIAS_Z]
        return 0
    if kind == QUAD_VEL:
        out[0] = x[DXP] - L * cb * db
        out[1] = x[DYP] + L * (sa * cb * da + ca * sb * db)
        out[2] = x[DZP] + L * (ca * cb * da - sa * sb * db)
        return 0
    phi, theta, psi = x[PHI], x[THETA], x[PSI]
    if kind == ATTITUDE:
        out[0] = phi
        out[1] = theta
        out[2] = psi
        return 0
    if kind == BODY_RATES:
        sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        dphi, dtheta, dpsi = x[DPHI], x[DTHETA], x[DPSI]
        out[0] = dphi - st * dpsi
        out[1] = cf * dtheta + sf * ct * dpsi
        out[2] = -sf * dtheta + cf * ct * dpsi
        return 0
    R = np.empty((3, 3))
    _rotation(phi, theta, psi, R)
    if kind == CABLE:
        # d (world) = -rho; body FLU = R^T d; FRD flips y and z.
        w0, w1, w2 = sb, ca * cb, -sa * cb
        fx = R[0, 0] * w0 + R[1, 0] * w1 + R[2, 0] * w2
        fy = R[0, 1] * w0 + R[1, 1] * w1 + R[2, 1] * w2
        fz = R[0, 2] * w0 + R[1, 2] * w1 + R[2, 2] * w2
        dx, dy, dz = fx, -fy, -fz
        out[0] = math.atan2(-dy, dz)
        out[1] = math.asin(min(1.0, max(-1.0, dx)))
        if x.shape[0] > OFFSET_Y:
            out[0] += x[OFFSET_X]
            out[1] += x[OFFSET_Y]
        return 0
    # ACCEL: a_Q = p_P'' + L rho'', rho'' from the model's q''.
    dxv = np.empty(x.shape[0])
    status = _derivative(x, omega, mixer, p, dxv)
    if status != 0:
        return status
    dda, ddb = dxv[DALPHA], dxv[DBETA]
    s2 = da * da + db * db
    r0 = sb * db * db - cb * ddb
    r1 = ca * cb * s2 - 2.0 * sa * sb * da * db + sa * cb * dda + ca * sb * ddb
    r2 = -sa * cb * s2 - 2.0 * ca * sb * da * db + ca * cb * dda - sa * sb * ddb
    f0 = dxv[DXP] + L * r0
    f1 = dxv[DYP] + L * r1
    f2 = dxv[DZP] + L * r2 + p[_G]
    out[0] = R[0, 0] * f0 + R[1, 0] * f1 + R[2, 0] * f2
    out[1] = R[0, 1] * f0 + R[1, 1] * f1 + R[2, 1] * f2
    out[2] = R[0, 2] * f0 + R[1, 2] * f1 + R[2, 2] * f2
    return 0


@_njit
def _step_size(v):
    return 1e-6 * max(1.0, abs(v))


@_njit
def dynamics_jacobian(x, f0, omega, mixer, p, A):
    """A = d(x')/dx (n x n) by forward differences from f0 = x'(x); plant status code."""
    n = x.shape[0]
    xp = x.copy()
    fp = np.empty(n)
    for j in range(N):
        h = _step_size(x[j])
        xp[j] = x[j] + h
        s = _derivative(xp, omega, mixer, p, fp)
        xp[j] = x[j]
        if s != 0:
            return s
        for i in range(n):
            A[i, j] = (fp[i] - f0[i]) / h
    for j in range(N, n):  # nothing depends on the offsets
        for i in range(n):
            A[i, j] = 0.0
    return 0


@_njit
def _rk4(x, omega, mixer, p, dt):
    k1 = np.empty(x.shape[0])
    s = _derivative(x, omega, mixer, p, k1)
    if s != 0:
        return s
    return _rk4_from(x, k1, omega, mixer, p, dt)


@_njit
def _rk4_from(x, k1, omega, mixer, p, dt):
    """One RK4 step of x (in place) given k1 = x'(x)."""
    n = x.shape[0]
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    s = 0
    for i in range(n):
        xt[i] = x[i] + 0.5 * dt * k1[i]
    s |= _derivative(xt, omega, mixer, p, k2)
    for i in range(n):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    s |= _derivative(xt, omega, mixer, p, k3)
    for i in range(n):
        xt[i] = x[i] + dt * k3[i]
    s |= _derivative(xt, omega, mixer, p, k4)
    if s != 0:
        return s
    for i in range(n):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return 0


@_njit
def propagate_state(x, omegas, dts, mixer, p):
    """Advance x (in place) by RK4 steps dts[k] with rotor speeds omegas[k]; status code.

    The state-only prediction from the fusion horizon to the instant a command applies.
    """
    for k in range(dts.shape[0]):
        s = _rk4(x, omegas[k], mixer, p, dts[k])
        if s != 0:
            return s
    for i in range(N):
        if not math.isfinite(x[i]):
            return NONFINITE
    return 0


@_njit
def predict(x, P, A, omega, mixer, p, q_accel, dt, relinearize):
    """One EKF prediction step over dt seconds (in place): x by RK4, P by the linearization.

    ``A`` (n x n) is the dynamics Jacobian: re-evaluated at x when ``relinearize``, else
    reused from the previous step (the caller bounds how old it gets; the measurement
    instants of one control period are often under a millisecond apart). ``q_accel`` (8) holds
    the spectral densities of white noise on the generalized accelerations (xP'', yP'', zP'',
    alpha'', beta'', phi'', theta'', psi''), units^2/s^3: each (coordinate, rate) pair gets
    the discrete noise of a white-noise acceleration, q [[dt^3/3, dt^2/2], [dt^2/2, dt]].
    ``q_accel[8]`` and ``q_accel[9]``, where the state carries the encoder offsets and the
    position bias, are their random walks' densities (rad^2/s, m^2/s). The transition is
    I + A dt + (A dt)^2 / 2. Returns a status code; on failure nothing changes.
    """
    if dt <= 0.0:
        return 0
    n = x.shape[0]
    f0 = np.empty(n)
    if _derivative(x, omega, mixer, p, f0) != 0:
        return SINGULAR
    if relinearize and dynamics_jacobian(x, f0, omega, mixer, p, A) != 0:
        return SINGULAR
    xn = x.copy()
    if _rk4_from(xn, f0, omega, mixer, p, dt) != 0:
        return SINGULAR
    for i in range(N):
        if not math.isfinite(xn[i]):
            return NONFINITE
    Ah = A * dt
    Phi = np.eye(n) + Ah + 0.5 * (Ah @ Ah)
    Pn = Phi @ P @ Phi.T
    for k in range(8):
        q = q_accel[k]
        i, j = 2 * k, 2 * k + 1  # a coordinate and its rate (the state's layout)
        Pn[i, i] += q * dt * dt * dt / 3.0
        Pn[i, j] += q * dt * dt / 2.0
        Pn[j, i] += q * dt * dt / 2.0
        Pn[j, j] += q * dt
    for i in range(N, n):
        Pn[i, i] += q_accel[8 if i <= OFFSET_Y else 9] * dt
    x[:] = xn
    P[:, :] = 0.5 * (Pn + Pn.T)
    return 0


@_njit
def measure_stack(kinds, x, omega, mixer, p, out):
    """h of several kinds, one after the other, into ``out``; plant status code."""
    at = 0
    for kind in kinds:
        m = KIND_SIZES_ARRAY[kind]
        s = measure(kind, x, omega, mixer, p, out[at : at + m])
        if s != 0:
            return s
        at += m
    return 0


@_njit
def _angle_mask(kinds, m):
    mask = np.zeros(m, dtype=np.bool_)
    at = 0
    for kind in kinds:
        size = KIND_SIZES_ARRAY[kind]
        if kind == ATTITUDE:
            mask[at : at + size] = True
        at += size
    return mask


@_njit
def measurement_jacobian(kinds, x, hx, omega, mixer, p, wrap, H):
    """H = dh/dx (m x n) by forward differences from hx = h(x); plant status code."""
    m = hx.shape[0]
    xp = x.copy()
    hp = np.empty(m)
    for j in range(x.shape[0]):
        h = _step_size(x[j])
        xp[j] = x[j] + h
        s = measure_stack(kinds, xp, omega, mixer, p, hp)
        xp[j] = x[j]
        if s != 0:
            return s
        for i in range(m):
            d = hp[i] - hx[i]
            if wrap[i]:
                d = _wrap(d)
            H[i, j] = d / h
    return 0


@_njit
def check_reading(kinds, z, std, limits):
    """0 if z (finite, within ``limits`` per kind) and std (positive) can be fused, 1 if
    something is non-finite or std not positive, 2 if a value is out of range."""
    for i in range(z.shape[0]):
        if not (math.isfinite(z[i]) and math.isfinite(std[i]) and std[i] > 0.0):
            return 1
    at = 0
    for kind in kinds:
        m = KIND_SIZES_ARRAY[kind]
        for i in range(at, at + m):
            if abs(z[i]) > limits[kind]:
                return 2
        at += m
    return 0


@_njit
def update(kinds, z, std, x, P, omega, mixer, p, gate, y, nis_out):
    """EKF update with one reading z (m) of the stacked ``kinds``, noise std (m) each.

    A message is one reading (e.g. LOCAL_POSITION_NED: QUAD_POS and QUAD_VEL), gated as a
    whole. The innovation y (m, out) and NIS = y' S^-1 y (``nis_out[0]``) are written in every
    case; the state is corrected only if NIS <= ``gate`` (the chi-square bound for m degrees
    of freedom). The covariance update is P - K H P, symmetrized, with its diagonal kept
    positive: a fifth of the cost of Joseph's form, which the optimal gain does not need.
    """
    m = z.shape[0]
    n = x.shape[0]
    hx = np.empty(m)
    if measure_stack(kinds, x, omega, mixer, p, hx) != 0:
        return SINGULAR
    wrap = _angle_mask(kinds, m)
    for i in range(m):
        y[i] = z[i] - hx[i]
        if wrap[i]:
            y[i] = _wrap(y[i])
    H = np.empty((m, n))
    if measurement_jacobian(kinds, x, hx, omega, mixer, p, wrap, H) != 0:
        return SINGULAR
    R = np.zeros((m, m))
    for i in range(m):
        R[i, i] = std[i] * std[i]
    PHt = P @ H.T
    S = H @ PHt + R
    for i in range(m):
        if not (S[i, i] > 0.0):
            return SINGULAR
    Sinv_y = np.linalg.solve(S, y)
    nis = 0.0
    for i in range(m):
        nis += y[i] * Sinv_y[i]
    nis_out[0] = nis
    if not math.isfinite(nis):
        return NONFINITE
    if nis > gate:
        return GATED
    K = np.linalg.solve(S, PHt.T).T  # S is symmetric: K = P H' S^-1
    dx = K @ y
    for i in range(n):
        if not math.isfinite(dx[i]):
            return NONFINITE
    for i in range(n):
        x[i] += dx[i]
    Pn = P - K @ (H @ P)
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = v
            Pn[j, i] = v
        if not (Pn[i, i] > 0.0):
            Pn[i, i] = 1e-12
    P[:, :] = Pn
    return FUSED
