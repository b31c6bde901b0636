"""The bridge's estimator (:class:`~quadpayload.bridge.estimation.PayloadEstimator` and its
:class:`~quadpayload.bridge.estimation.rotors.RotorSpeeds`) as compiled pieces of
:mod:`.sensed_loop_kernel`, on its common path: readings in time order, no rollback.

The same arithmetic in the same order as the methods each function names, around the
estimator's own kernels (:mod:`quadpayload.bridge.estimation.kernels`); the first state comes
from :func:`quadpayload.bridge.estimation.initial.initial_state` itself.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.bridge.estimation import kernels as ek
from quadpayload.bridge.estimation.config import LATEST_KEPT, SAME_INSTANT_S
from quadpayload.bridge.estimation.readings import LIMITS
from quadpayload.sim.plant.state import ALPHA, BETA, XP, YP, ZP

#: The sensors, as the estimator keeps them (indices of the per-sensor arrays).
POSITION, ATTITUDE, IMU, CABLE = 0, 1, 2, 3
#: What each sensor's reading holds (the converters' kinds) and its size.
_KINDS_POSITION = (ek.QUAD_POS, ek.QUAD_VEL)
_KINDS_ATTITUDE = (ek.ATTITUDE, ek.BODY_RATES)
_KINDS_IMU = (ek.ACCEL,)
_KINDS_CABLE = (ek.CABLE,)
SIZES = np.array([6, 6, 3, 2], dtype=np.int64)

#: Indices of ``cfg`` (the estimator's configuration it reads).
C_MAX_STEP, C_RELIN, C_MAX_FUSION_DELAY, C_FUTURE_TOL, C_INIT_WINDOW = 0, 1, 2, 3, 4
C_CONVERGE_MIN, C_MAX_POS_STD, C_MAX_ANGLE_STD, C_MAX_SENSOR_AGE = 5, 6, 7, 8
C_CABLE_OFFSET_STD, C_POSITION_BIAS_STD, C_WIND_STD, C_AIR_STD = 9, 10, 11, 12
C_VAR_LENGTH, C_VAR_MASS, C_LAG, C_ESC_WEIGHT, C_COMMAND_DELAY = 13, 14, 15, 16, 17
N_CONFIG = 18

_njit = numba.njit(cache=True, nogil=True)


# ------------------------------------------------------------------ the rotor-speed model
@_njit
def speed(t, before, rot_t, rot_v, rot_n, initial, lag, out):
    """:meth:`RotorSpeeds._propagate_tuple` into ``out``. ``rot_t`` rows: 0 the command
    times, 1 the ESC sample times; ``rot_v[0]`` the commands, ``rot_v[1]`` the speeds at each
    command's instant, ``rot_v[2]`` the ESC samples; ``rot_n`` the counts (commands, ESC)."""
    n = rot_n[0] if before < 0 else before
    while n > 0 and rot_t[0, n - 1] > t:
        n -= 1
    j = rot_n[1]
    while j > 0 and rot_t[1, j - 1] > t:
        j -= 1
    j -= 1
    t_c = rot_t[0, n - 1] if n > 0 else -math.inf
    if j >= 0 and rot_t[1, j] >= t_c:
        t0 = rot_t[1, j]
        w0 = rot_v[2, j]
    elif n > 0:
        t0 = t_c
        w0 = rot_v[1, n - 1]
    else:
        for i in range(4):
            out[i] = initial[i]
        return
    if n == 0:
        for i in range(4):
            out[i] = w0[i]
        return
    c = rot_v[0, n - 1]
    if lag <= 0.0:
        for i in range(4):
            out[i] = c[i]
        return
    e = math.exp(-(t - t0) / lag)
    for i in range(4):
        out[i] = c[i] + (w0[i] - c[i]) * e


@_njit
def command(t, omega, rot_t, rot_v, rot_n, initial, lag):
    """:meth:`RotorSpeeds.command`; False when the history is full."""
    n = rot_n[0]
    if n == rot_t.shape[1]:
        return False
    if n > 0 and t < rot_t[0, n - 1]:
        t = rot_t[0, n - 1]
    w = np.empty(4)
    speed(t, -1, rot_t, rot_v, rot_n, initial, lag, w)
    rot_t[0, n] = t
    for i in range(4):
        rot_v[0, n, i] = omega[i]
        rot_v[1, n, i] = w[i]
    rot_n[0] = n + 1
    return True


@_njit
def measured(t, omega, rot_t, rot_v, rot_n, initial, lag, esc_weight):
    """:meth:`RotorSpeeds.measured` (the range checks of the estimator's
    ``rotor_speeds_measured`` before it); False when the history is full."""
    for i in range(4):
        if not math.isfinite(omega[i]) or omega[i] < 0.0 or omega[i] > 1e4:
            return True  # refused and counted by the estimator: nothing changes
    j = rot_n[1]
    if j > 0 and t <= rot_t[1, j - 1]:
        return True
    if j == rot_t.shape[1]:
        return False
    m = np.empty(4)
    for i in range(4):
        m[i] = omega[i]
    if esc_weight < 1.0 and (j > 0 or rot_n[0] > 0):
        model = np.empty(4)
        speed(t, -1, rot_t, rot_v, rot_n, initial, lag, model)
        for i in range(4):
            m[i] = model[i] + esc_weight * (m[i] - model[i])
    rot_t[1, j] = t
    for i in range(4):
        rot_v[2, j, i] = m[i]
    rot_n[1] = j + 1
    first = rot_n[0]
    while first > 0 and rot_t[0, first - 1] > t:
        first -= 1
    w = np.empty(4)
    for i in range(first, rot_n[0]):
        speed(rot_t[0, i], i, rot_t, rot_v, rot_n, initial, lag, w)
        for c in range(4):
            rot_v[1, i, c] = w[c]
    return True


# ------------------------------------------------------------------ the estimator
@_njit
def update(sensor, z, std, x, P, omega, mixer, p, gate, y, nis):
    if sensor == POSITION:
        return ek.update(_KINDS_POSITION, z, std, x, P, omega, mixer, p, gate, y, nis)
    if sensor == ATTITUDE:
        return ek.update(_KINDS_ATTITUDE, z, std, x, P, omega, mixer, p, gate, y, nis)
    if sensor == IMU:
        return ek.update(_KINDS_IMU, z, std, x, P, omega, mixer, p, gate, y, nis)
    return ek.update(_KINDS_CABLE, z, std, x, P, omega, mixer, p, gate, y, nis)


@_njit
def check(sensor, z, std):
    if sensor == POSITION:
        return ek.check_reading(_KINDS_POSITION, z, std, LIMITS)
    if sensor == ATTITUDE:
        return ek.check_reading(_KINDS_ATTITUDE, z, std, LIMITS)
    if sensor == IMU:
        return ek.check_reading(_KINDS_IMU, z, std, LIMITS)
    return ek.check_reading(_KINDS_CABLE, z, std, LIMITS)


@_njit
def predict_to(t, ef, x, P, A, omega_now, mixer, p, q, cfg, rot_t, rot_v, rot_n, initial):
    """:meth:`PayloadEstimator._predict_to`; False if the model refused a step. ``ef`` holds
    the filter's times: 0 t_s, 1 the linearization's, 2 the rotor speeds'."""
    lag = cfg[C_LAG]
    while t - ef[0] > SAME_INSTANT_S:
        dt = min(cfg[C_MAX_STEP], t - ef[0])
        ef[2] = ef[0] + 0.5 * dt
        speed(ef[2], -1, rot_t, rot_v, rot_n, initial, lag, omega_now)
        relin = ef[0] - ef[1] >= cfg[C_RELIN] - 1e-9
        if ek.predict(x, P, A, omega_now, mixer, p, q, dt, relin) != 0:
            return False
        if relin:
            ef[1] = ef[0]
        ef[0] += dt
    return True


@_njit
def release_parameters(x, P, var_l, var_m):
    """:meth:`PayloadEstimator._release_parameters`."""
    n = x.shape[0]
    P[ek.PAYLOAD_MASS, ek.PAYLOAD_MASS] += var_m
    a, b = x[ALPHA], x[BETA]
    r0, r1, r2 = -math.sin(b), -math.cos(a) * math.cos(b), math.sin(a) * math.cos(b)
    J = np.zeros(n)
    J[XP], J[YP], J[ZP] = -r0, -r1, -r2
    J[ek.CABLE_LENGTH] = 1.0
    for i in range(n):
        for j in range(n):
            P[i, j] += var_l * (J[i] * J[j])


@_njit
def max_std(P, i0, i1, i2, count):
    worst = 0.0
    for c in range(count):
        i = i0 if c == 0 else i1 if c == 1 else i2
        v = P[i, i]
        if math.isnan(v):
            return math.nan
        worst = max(worst, v)
    return math.sqrt(worst)


@numba.njit(cache=True)
def initialize(lat_t, lat_z, lat_n, stds, cfg, e_params, n_states, xe, Pe, ef, seen, last_fused,
               pend_t, pend_s, pend_z, n_pend):  # fmt: skip
    """:meth:`PayloadEstimator._try_initialize` from the readings kept per sensor (``lat_*``:
    rings of the last LATEST_KEPT, ``lat_n`` how many came): the first state into ``xe``,
    ``Pe``, ``ef[0]``; the pending readings up to it dropped. Returns (started, t0, pending)."""
    if lat_n[POSITION] > 0 and lat_n[ATTITUDE] > 0 and lat_n[CABLE] > 0:
        t_ref = math.inf
        for s in (POSITION, ATTITUDE, CABLE):
            t_ref = min(t_ref, lat_t[s, (lat_n[s] - 1) % LATEST_KEPT])
        chosen = np.full(4, -1, dtype=np.int64)
        for s in range(4):
            cnt = lat_n[s]
            if cnt == 0:
                continue
            start = max(0, cnt - LATEST_KEPT)
            best = -1
            best_d = math.inf
            for j in range(start, cnt):
                d = abs(lat_t[s, j % LATEST_KEPT] - t_ref)
                if d < best_d:
                    best_d = d
                    best = j % LATEST_KEPT
            if best_d <= cfg[C_INIT_WINDOW]:
                chosen[s] = best
        ok = chosen[POSITION] >= 0 and chosen[ATTITUDE] >= 0
        # the chosen sensors a strict subset of the required ones: not yet
        if ok and chosen[IMU] < 0 and chosen[CABLE] < 0:
            ok = False
        if ok:
            t0 = max(lat_t[POSITION, chosen[POSITION]], lat_t[ATTITUDE, chosen[ATTITUDE]])
            has_cable = chosen[CABLE] >= 0
            if has_cable:
                t0 = max(t0, lat_t[CABLE, chosen[CABLE]])
            zp = lat_z[POSITION, chosen[POSITION]]
            za = lat_z[ATTITUDE, chosen[ATTITUDE]]
            zc = lat_z[CABLE, chosen[CABLE]] if has_cable else lat_z[CABLE, 0]
            pos_std = max(stds[POSITION, 0], max(stds[POSITION, 1], stds[POSITION, 2]))
            vel_std = max(stds[POSITION, 3], max(stds[POSITION, 4], stds[POSITION, 5]))
            qp = zp[0:3].copy()
            qv = zp[3:6].copy()
            eu = za[0:3].copy()
            br = za[3:6].copy()
            cab = zc[0:2].copy()
            Lnom = e_params[2]
            with numba.objmode(x16="float64[:]", P16="float64[:,:]"):
                x16, P16 = _initial(qp, qv, eu, br, cab, has_cable, Lnom, pos_std,
                                    vel_std)  # fmt: skip
            for i in range(n_states):
                xe[i] = 0.0
                for j in range(n_states):
                    Pe[i, j] = 0.0
            for i in range(16):
                xe[i] = x16[i]
                for j in range(16):
                    Pe[i, j] = P16[i, j]
            v_off = cfg[C_CABLE_OFFSET_STD] ** 2
            Pe[ek.OFFSET_X, ek.OFFSET_X] = v_off
            Pe[ek.OFFSET_Y, ek.OFFSET_Y] = v_off
            v_b = cfg[C_POSITION_BIAS_STD] ** 2
            for i in (ek.BIAS_X, ek.BIAS_Y, ek.BIAS_Z):
                Pe[i, i] = v_b
            xe[ek.CABLE_LENGTH] = Lnom
            xe[ek.PAYLOAD_MASS] = e_params[0]
            for i in range(ek.NF, min(n_states, ek.NF_WIND)):
                Pe[i, i] = cfg[C_WIND_STD] ** 2
            for i in range(ek.NF_WIND, n_states):
                Pe[i, i] = cfg[C_AIR_STD] ** 2
            ef[0] = t0
            for s in range(4):
                if seen[s]:
                    last_fused[s] = t0
            keep = 0
            for j in range(n_pend):
                if pend_t[j] > t0:
                    pend_t[keep] = pend_t[j]
                    pend_s[keep] = pend_s[j]
                    for i in range(6):
                        pend_z[keep, i] = pend_z[j, i]
                    keep += 1
            return True, t0, keep
    return False, 0.0, n_pend


def _initial(qp, qv, eu, br, cab, has_cable, length, pos_std, vel_std):
    """The estimator's own first state (called from the compiled loop, once per run)."""
    from quadpayload.bridge.estimation.initial import initial_state

    x16, P16 = initial_state(qp, qv, eu, br, cab if has_cable else None, length,
                             float(pos_std), float(vel_std))  # fmt: skip
    return np.ascontiguousarray(x16, dtype=float), np.ascontiguousarray(P16, dtype=float)
