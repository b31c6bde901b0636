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
#: quad position the autopilot reports (NWU, m), a random walk (PX4's estimate drifts), then
#: the cable length (m) and the payload mass (kg) the physics flies, slowly varying unknowns
#: (the airframe file's values are only their prior means).
OFFSET_X, OFFSET_Y = N, N + 1
BIAS_X, BIAS_Y, BIAS_Z = N + 2, N + 3, N + 4
CABLE_LENGTH, PAYLOAD_MASS = N + 5, N + 6
NF = N + 7
#: Optionally (wind), an unmodelled force on the payload (world NWU, N), a random walk: the
#: plant's external payload force input. A filter state of NF_WIND entries carries it.
WIND_X, WIND_Y, WIND_Z = NF, NF + 1, NF + 2
NF_WIND = NF + 3
#: Optionally after those (wind and a quad drag), the air's horizontal velocity (world NWU,
#: m/s), a random walk: the quad's drag is k (v_air - v_Q) (the plant's ext[3:6]); with the air
#: taken as still, a breeze's steady k v_air on the quad has no state to go to and the filter
#: puts it into the payload's force and the encoder's offsets, claiming a confidence it does
#: not have. Horizontal only: a vertical k v_air would be the same to every reading as the
#: payload force's vertical component.
AIR_X, AIR_Y = NF_WIND, NF_WIND + 1
NF_AIR = NF_WIND + 2
#: Entries of the plant's parameter vector (:class:`~quadpayload.sim.plant.model.Plant`).
_MP, _LR, _G = 0, 2, 3
#: Smallest cable length and payload mass the model is evaluated at (the estimate of either
#: may wander below during a transient; the plant's mass matrix needs them positive).
MIN_CABLE_M, MIN_MASS_KG = 0.05, 1e-3
#: Plant states the dynamics depend on (the payload position does not: no position-dependent
#: force), then the parameters: the columns of the dynamics Jacobian worth differencing.
_DYNAMIC_COLUMNS = np.array([DXP, DYP, DZP, ALPHA, DALPHA, BETA, DBETA, PHI, DPHI, THETA,
                             DTHETA, PSI, DPSI, CABLE_LENGTH, PAYLOAD_MASS, WIND_X, WIND_Y,
                             WIND_Z, AIR_X, AIR_Y])  # fmt: skip
#: Where each state beyond the plant's finds its random walk's density in ``q_accel``.
_WALK_INDEX = np.array([8, 8, 9, 9, 9, 10, 11, 12, 12, 12, 13, 13])


def _kind_columns() -> np.ndarray:
    """KIND_COLUMNS[kind, j]: whether h of ``kind`` can depend on filter state j (the
    measurement Jacobian is differenced over these columns only; the rest are zero)."""
    cols = np.zeros((len(KIND_SIZES), NF_AIR), dtype=np.bool_)
    cols[QUAD_POS, [XP, YP, ZP, ALPHA, BETA, BIAS_X, BIAS_Y, BIAS_Z, CABLE_LENGTH]] = True
    cols[QUAD_VEL, [DXP, DYP, DZP, ALPHA, DALPHA, BETA, DBETA, CABLE_LENGTH]] = True
    cols[ATTITUDE, [PHI, THETA, PSI]] = True
    cols[BODY_RATES, [PHI, DPHI, THETA, DTHETA, DPSI]] = True
    cols[CABLE, [ALPHA, BETA, PHI, THETA, PSI, OFFSET_X, OFFSET_Y]] = True
    # the specific force goes through the dynamics: every state they depend on
    cols[ACCEL, [DXP, DYP, DZP, ALPHA, DALPHA, BETA, DBETA, PHI, DPHI, THETA, DTHETA, PSI,
                 DPSI, CABLE_LENGTH, PAYLOAD_MASS, WIND_X, WIND_Y, WIND_Z, AIR_X,
                 AIR_Y]] = True  # fmt: skip
    return cols


KIND_COLUMNS = _kind_columns()
_njit = numba.njit(cache=True, nogil=True)


@_njit
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@_njit
def _cable_length(x, p):
    """The cable length the model uses: the filter's estimate where it carries one, m."""
    if x.shape[0] > CABLE_LENGTH:
        return max(x[CABLE_LENGTH], MIN_CABLE_M)
    return p[_LR]


#: Length of the scratch array :func:`_derivative` works in (external force, wrench, q'',
#: M11, M22, parameters): allocated once per kernel call, not once per evaluation.
WORK = 7 + 6 + 8 + 25 + 9 + 8
#: The parameter vector's optional eighth entry: the quad's linear drag coefficient k,
#: N/(m/s): the force k (v_air - v_Q) at its centre (the plant kernels' ``ext[6]``; v_air is
#: the air states' where the filter carries them, else the air is taken as still).
QUAD_DRAG = 7


@_njit
def _derivative(x, omega, mixer, p, dx, ws):
    """x' of the filter state (the plant's; the parameters and offsets beyond it are
    constant: their random walks are the process noise's); ``ws`` is scratch (WORK)."""
    ext = ws[0:7]
    ext[:] = 0.0
    if x.shape[0] > WIND_Z:
        ext[0] = x[WIND_X]
        ext[1] = x[WIND_Y]
        ext[2] = x[WIND_Z]
    if x.shape[0] > AIR_Y:
        ext[3] = x[AIR_X]
        ext[4] = x[AIR_Y]
    if p.shape[0] > QUAD_DRAG:
        ext[6] = p[QUAD_DRAG]
    for i in range(N, x.shape[0]):
        dx[i] = 0.0
    if x.shape[0] > PAYLOAD_MASS:
        pe = ws[55 : 55 + p.shape[0]]
        pe[:] = p
        pe[_LR] = max(x[CABLE_LENGTH], MIN_CABLE_M)
        pe[_MP] = max(x[PAYLOAD_MASS], MIN_MASS_KG)
        p = pe
    return plant_kernels.derivative(
        x,
        omega,
        mixer,
        ext,
        p,
        dx,
        ws[7:13],
        ws[13:21],
        ws[21:46].reshape((5, 5)),
        ws[46:55].reshape((3, 3)),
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
    L = _cable_length(x, p)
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
    status = _derivative(x, omega, mixer, p, dxv, np.empty(WORK))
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
    ws = np.empty(WORK)
    A[:, :] = 0.0  # nothing depends on the payload position, offsets or biases
    for jj in range(_DYNAMIC_COLUMNS.shape[0]):
        j = _DYNAMIC_COLUMNS[jj]
        if j >= n:
            continue
        h = _step_size(x[j])
        xp[j] = x[j] + h
        s = _derivative(xp, omega, mixer, p, fp, ws)
        xp[j] = x[j]
        if s != 0:
            return s
        for i in range(n):
            A[i, j] = (fp[i] - f0[i]) / h
    return 0


@_njit
def _rk4(x, omega, mixer, p, dt, ws):
    k1 = np.empty(x.shape[0])
    s = _derivative(x, omega, mixer, p, k1, ws)
    if s != 0:
        return s
    return _rk4_from(x, k1, omega, mixer, p, dt, ws)


@_njit
def _rk4_from(x, k1, omega, mixer, p, dt, ws):
    """One RK4 step of x (in place) given k1 = x'(x)."""
    n = x.shape[0]
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    s = 0
    for i in range(n):
        xt[i] = x[i] + 0.5 * dt * k1[i]
    s |= _derivative(xt, omega, mixer, p, k2, ws)
    for i in range(n):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    s |= _derivative(xt, omega, mixer, p, k3, ws)
    for i in range(n):
        xt[i] = x[i] + dt * k3[i]
    s |= _derivative(xt, omega, mixer, p, k4, ws)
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
    ws = np.empty(WORK)
    for k in range(dts.shape[0]):
        s = _rk4(x, omegas[k], mixer, p, dts[k], ws)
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
    ws = np.empty(WORK)
    if _derivative(x, omega, mixer, p, f0, ws) != 0:
        return SINGULAR
    if relinearize and dynamics_jacobian(x, f0, omega, mixer, p, A) != 0:
        return SINGULAR
    xn = x.copy()
    if _rk4_from(xn, f0, omega, mixer, p, dt, ws) != 0:
        return SINGULAR
    for i in range(N):
        if not math.isfinite(xn[i]):
            return NONFINITE
    x[:] = xn
    propagate_covariance(P, A, q_accel, dt)
    return 0


@_njit
def propagate_covariance(P, A, q_accel, dt):
    """P <- Phi P Phi' + Q over dt (in place), Phi = I + A dt + (A dt)^2 / 2 (see
    :func:`predict` for Q)."""
    n = P.shape[0]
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
        Pn[i, i] += q_accel[_WALK_INDEX[i - N]] * dt
    for i in range(n):
        for j in range(i, n):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            P[i, j] = v
            P[j, i] = v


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
    H[:, :] = 0.0
    cols = np.empty(x.shape[0], dtype=np.int64)
    for c in range(_used_columns(kinds, x.shape[0], cols)):
        j = cols[c]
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
def _used_columns(kinds, n, cols):
    """The filter states any of ``kinds`` depends on, into ``cols``; returns their count."""
    nc = 0
    for j in range(n):
        used = j >= KIND_COLUMNS.shape[1]
        for kind in kinds:
            used |= KIND_COLUMNS[kind, j]
        if used:
            cols[nc] = j
            nc += 1
    return nc


@_njit
def _cholesky(S, m):
    """S = L L' in place (L in the lower triangle) for a small SPD S; False if it is not."""
    for j in range(m):
        d = S[j, j]
        for q in range(j):
            d -= S[j, q] * S[j, q]
        if not (d > 0.0):
            return False
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, m):
            t = S[i, j]
            for q in range(j):
                t -= S[i, q] * S[j, q]
            S[i, j] = t / d
    return True


@_njit
def _cholesky_solve(L, b, m):
    """b <- (L L')^-1 b, L from :func:`_cholesky`."""
    for i in range(m):
        t = b[i]
        for q in range(i):
            t -= L[i, q] * b[q]
        b[i] = t / L[i, i]
    for i in range(m - 1, -1, -1):
        t = b[i]
        for q in range(i + 1, m):
            t -= L[q, i] * b[q]
        b[i] = t / L[i, i]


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
    # H is sparse (a kind depends on a few states): the products run over its used columns.
    cols = np.empty(n, dtype=np.int64)
    nc = _used_columns(kinds, n, cols)
    PHt = np.zeros((n, m))
    for i in range(n):
        for c in range(nc):
            j = cols[c]
            pij = P[i, j]
            for r in range(m):
                PHt[i, r] += pij * H[r, j]
    S = np.empty((m, m))
    for r in range(m):
        for q in range(m):
            acc = 0.0
            for c in range(nc):
                acc += H[r, cols[c]] * PHt[cols[c], q]
            S[r, q] = acc
        S[r, r] += std[r] * std[r]
    for r in range(m):
        for q in range(r + 1, m):
            v = 0.5 * (S[r, q] + S[q, r])
            S[r, q] = v
            S[q, r] = v
    if not _cholesky(S, m):
        return SINGULAR
    sy = y.copy()
    _cholesky_solve(S, sy, m)
    nis = 0.0
    for i in range(m):
        nis += y[i] * sy[i]
    nis_out[0] = nis
    if not math.isfinite(nis):
        return NONFINITE
    if nis > gate:
        return GATED
    # K = P H' S^-1, row by row (S^-1 applied to each row of P H').
    K = np.empty((n, m))
    row = np.empty(m)
    for i in range(n):
        for r in range(m):
            row[r] = PHt[i, r]
        _cholesky_solve(S, row, m)
        for r in range(m):
            K[i, r] = row[r]
    dx = np.zeros(n)
    for i in range(n):
        for r in range(m):
            dx[i] += K[i, r] * y[r]
        if not math.isfinite(dx[i]):
            return NONFINITE
    for i in range(n):
        x[i] += dx[i]
    # P - K H P = P - K (P H')' (P symmetric), symmetric by construction.
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for r in range(m):
                acc += K[i, r] * PHt[j, r]
            v = 0.5 * (P[i, j] + P[j, i]) - acc
            P[i, j] = v
            P[j, i] = v
        if not (P[i, i] > 0.0):
            P[i, i] = 1e-12
    return FUSED
