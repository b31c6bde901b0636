"""Compiled (numba) kernels of the hybrid cable model: taut steps with event checks, slack steps.

Plain arrays only; :mod:`.hybrid` holds the Python-facing integrator and the event handling.

Taut phase: the paper's 16-state model, stepped with exactly the arithmetic of
:func:`quadpayload.sim.plant.kernels.rk4_steps` (so results are bitwise identical while nothing
happens), plus the end-of-step derivative, which doubles as the next step's first RK4 stage and
gives the cable tension for free.

Slack phase, body state ``y`` (18, world NWU / body FLU, SI)::

    y = [xQ, yQ, zQ, vxQ, vyQ, vzQ, phi, theta, psi, dphi, dtheta, dpsi,
         xP, yP, zP, vxP, vyP, vzP]

The quad is a rigid body driven by the same rotor wrench (through the mixer) and the same
Euler-rate dynamics (the paper's M22 block); the payload is a point mass; the cable exerts
nothing. A body resting on the ground (flag set) is held at z = 0 (payload) or z = gear height
(quad) and slides with Coulomb friction (implicit, always dissipative update); a quad on the
ground also keeps its attitude (the landing gear holds it) until the rotors lift it off.

Kernels return a status: 0 ok, 1 singular, 2 non-finite, 3 non-finite input (as
:mod:`quadpayload.sim.plant.kernels`), 10 an event
happened in the step that was not taken (the caller redoes that step with event location).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.sim.plant import kernels
from quadpayload.sim.plant import state as layout
from quadpayload.sim.plant.body_kernels import body_power, quad_rates, rotate, rotor_power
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
    PHI,
    PSI,
    THETA,
    ZP,
)

OK, SINGULAR, NONFINITE = kernels.OK, kernels.SINGULAR, kernels.NONFINITE
NONFINITE_INPUT = kernels.NONFINITE_INPUT
EVENT = 10

N_SLACK = layout.N_BODY_STATES
#: Indices into the ground-parameter array ``gp``.
G_GEAR, G_MU_Q, G_MU_P, G_EPS, G_ENTER, G_EXIT, G_ENABLED = range(7)
N_GP = 7
#: Indices into the integer flag array.
F_QG, F_PG, F_LANDED = range(3)
#: Indices into the float status array ``st``.
S_SINCE, S_WORK, S_TENSION, S_QLIFT, S_PLIFT = range(5)
N_ST = 5
#: Layout of the taut first-stage cache: valid, omega (4), ext (7: the payload's force, the
#: air's velocity and the quad's drag coefficient, zeros beyond a 3-entry ``ext``), x (16),
#: k1 (16).
C_VALID, C_OMEGA, C_EXT, C_X, C_K1 = 0, 1, 5, 12, 28
N_EXT = 7
N_CACHE = 44
#: One float work array per integrator (fewer kernel arguments, less call overhead):
#: ground parameters, flags (as 0.0 / 1.0), status, first-stage cache, previous/next state.
W_GP, W_FLAGS, W_ST, W_CACHE, W_PREV = 0, 7, 10, 15, 59
N_WS = W_PREV + 18

_njit = numba.njit(cache=True, nogil=True)

ext_at = kernels.ext_at


@_njit
def tension(x, qdd, ext, p):
    """Cable tension, N, from payload Newton: mP aP = -mP g E3 + T rho + F_ext."""
    mP, g = p[0], p[3]
    sa, ca = math.sin(x[ALPHA]), math.cos(x[ALPHA])
    sb, cb = math.sin(x[BETA]), math.cos(x[BETA])
    fx = mP * qdd[0] - ext[0]
    fy = mP * qdd[1] - ext[1]
    fz = mP * qdd[2] + mP * g - ext[2]
    return -sb * fx - ca * cb * fy + sa * cb * fz


@_njit
def quad_height(x, p):
    """Height zQ of the quad's centre in the taut state x, m."""
    return x[ZP] + p[2] * math.sin(x[ALPHA]) * math.cos(x[BETA])


@_njit
def taut_power(x, wrench, ext, p, fw):
    """Power of the rotors (``wrench``: theirs alone), the external payload force and the force
    on the quad's centre (its drag, if ``ext`` has it) in the taut state x, W."""
    Lr = p[2]
    sa, ca = math.sin(x[ALPHA]), math.cos(x[ALPHA])
    sb, cb = math.sin(x[BETA]), math.cos(x[BETA])
    da, db = x[DALPHA], x[DBETA]
    vq0 = x[DXP] - Lr * cb * db
    vq1 = x[DYP] + Lr * (sa * cb * da + ca * sb * db)
    vq2 = x[DZP] + Lr * (ca * cb * da - sa * sb * db)
    pw = rotor_power(
        x[PHI], x[THETA], x[PSI], x[DPHI], x[DTHETA], x[DPSI], vq0, vq1, vq2, wrench, fw
    )
    f0, f1, f2 = kernels.quad_force(ext, vq0, vq1, vq2)
    pw += f0 * vq0 + f1 * vq1 + f2 * vq2
    return pw + ext[0] * x[DXP] + ext[1] * x[DYP] + ext[2] * x[DZP]


@_njit
def update_landed(flags, st, dt, gp):
    """Advance the landed detector by dt: set after gp[G_ENTER] s on the ground, cleared after
    gp[G_EXIT] s in the air; in between it keeps its value (hysteresis)."""
    st[S_SINCE] += dt
    if flags[F_QG] != 0:
        if st[S_SINCE] >= gp[G_ENTER]:
            flags[F_LANDED] = 1
    elif st[S_SINCE] >= gp[G_EXIT]:
        flags[F_LANDED] = 0


@_njit
def cached_accelerations(x, omega, ext, ws, qdd):
    """q'' at (x, omega, ext) into qdd from the first stage :func:`taut_steps` cached for the
    next step, when the cache belongs to exactly these inputs (then it is bitwise what
    :func:`.kernels.checked_accelerations` gives). Returns False, qdd untouched, otherwise."""
    cache = ws[W_CACHE:W_PREV]
    if cache[C_VALID] != 1.0:
        return False
    for i in range(4):
        if cache[C_OMEGA + i] != omega[i]:
            return False
    for i in range(N_EXT):
        if cache[C_EXT + i] != ext_at(ext, i):
            return False
    for i in range(16):
        if cache[C_X + i] != x[i]:
            return False
    for i in range(8):
        qdd[i] = cache[C_K1 + 2 * i + 1]
    return True


@_njit
def taut_steps(x, omega_cmd, omega, mixer, ext, p, dt, n_steps, lag_tau, omega_max, ws, track):
    """Advance the taut state x in place by up to n_steps RK4 steps; stop before an event.

    The state update is the arithmetic of :func:`quadpayload.sim.plant.kernels.rk4_steps`. After
    each step the derivative at the new state is evaluated once, with the rotor speeds the next step
    will have if the command stays: it is the next step's first stage (kept in ``cache`` with the
    inputs it belongs to) and gives the tension. (With a motor lag those speeds differ from the ones
    held in the step by one lag decrement; a tension turned negative by the speeds alone is located
    by the next step's bisection at that step's start.) If the tension fell below
    -gp[G_EPS], or payload or quad went below the ground, the step is not taken: x is left at
    the step's end, the work array's previous state holds its start, omega the speeds used,
    and EVENT is returned with
    the number of steps taken before it. A non-finite command or external force is refused
    (NONFINITE_INPUT) before anything moves; the command is saturated to [0, omega_max].
    Returns (status, steps_done).
    """
    if not (kernels._all_finite(omega_cmd) and kernels._all_finite(ext)):
        return NONFINITE_INPUT, 0
    cmd = np.empty(4)
    for i in range(4):
        cmd[i] = min(max(omega_cmd[i], 0.0), omega_max)
    gp = ws[W_GP:W_FLAGS]
    flags = ws[W_FLAGS:W_ST]
    st = ws[W_ST:W_CACHE]
    cache = ws[W_CACHE:W_PREV]
    x_prev = ws[W_PREV : W_PREV + 16]
    n = 16
    k1 = cache[C_K1 : C_K1 + n]
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    wrench = np.empty(6)
    fw = np.empty(3)
    qdd = np.empty(8)
    M11 = np.empty((5, 5))
    M22 = np.empty((3, 3))
    omega_next = np.empty(4)
    rotors = np.empty(6)
    decay = math.exp(-dt / lag_tau) if lag_tau > 0.0 else 0.0
    ground = gp[G_ENABLED] != 0.0
    for step in range(n_steps):
        for i in range(4):
            omega[i] = cmd[i] + (omega[i] - cmd[i]) * decay
        valid = cache[C_VALID] == 1.0
        if valid:
            for i in range(4):
                if cache[C_OMEGA + i] != omega[i]:
                    valid = False
            for i in range(N_EXT):
                if cache[C_EXT + i] != ext_at(ext, i):
                    valid = False
            for i in range(n):
                if cache[C_X + i] != x[i]:
                    valid = False
        if not valid:
            s = kernels.derivative(x, omega, mixer, ext, p, k1, wrench, qdd, M11, M22)
            if s != OK:
                cache[C_VALID] = 0.0
                return s, step
        for i in range(n):
            x_prev[i] = x[i]
        work = 0.0
        if track:  # the rotors' wrench alone (the derivative adds the quad's force)
            kernels.wrench_from_speeds(omega, mixer, rotors)
            work += taut_power(x, rotors, ext, p, fw)
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        if track:
            work += 2.0 * taut_power(xt, rotors, ext, p, fw)
        s = kernels.derivative(xt, omega, mixer, ext, p, k2, wrench, qdd, M11, M22)
        if s != OK:
            cache[C_VALID] = 0.0
            return s, step
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        if track:
            work += 2.0 * taut_power(xt, rotors, ext, p, fw)
        s = kernels.derivative(xt, omega, mixer, ext, p, k3, wrench, qdd, M11, M22)
        if s != OK:
            cache[C_VALID] = 0.0
            return s, step
        for i in range(n):
            xt[i] = x[i] + dt * k3[i]
        if track:
            work += taut_power(xt, rotors, ext, p, fw)
        s = kernels.derivative(xt, omega, mixer, ext, p, k4, wrench, qdd, M11, M22)
        if s != OK:
            cache[C_VALID] = 0.0
            return s, step
        finite = True
        for i in range(n):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if not math.isfinite(x[i]):
                finite = False
        if not finite:
            cache[C_VALID] = 0.0
            return NONFINITE, step
        # The next step's first stage, with the speeds the lag will give it (the same
        # expression as at the top of the loop, so the cached stage is valid bitwise).
        for i in range(4):
            omega_next[i] = cmd[i] + (omega[i] - cmd[i]) * decay
        s = kernels.derivative(x, omega_next, mixer, ext, p, k1, wrench, qdd, M11, M22)
        if s != OK:
            cache[C_VALID] = 0.0
            return s, step + 1
        cache[C_VALID] = 1.0
        for i in range(4):
            cache[C_OMEGA + i] = omega_next[i]
        for i in range(N_EXT):
            cache[C_EXT + i] = ext_at(ext, i)
        for i in range(n):
            cache[C_X + i] = x[i]
        T = tension(x, qdd, ext, p)
        if T < -gp[G_EPS] or (ground and (x[ZP] < 0.0 or quad_height(x, p) < gp[G_GEAR])):
            cache[C_VALID] = 0.0
            return EVENT, step
        st[S_TENSION] = T
        st[S_WORK] += dt / 6.0 * work
        update_landed(flags, st, dt, gp)
    return OK, n_steps


@_njit
def taut_advance(x, omega, mixer, ext, p, h, out, track):
    """One RK4 step of size h from x into out (x untouched); returns (status, work_j)."""
    n = 16
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    wrench = np.empty(6)
    fw = np.empty(3)
    qdd = np.empty(8)
    M11 = np.empty((5, 5))
    M22 = np.empty((3, 3))
    s = kernels.derivative(x, omega, mixer, ext, p, k1, wrench, qdd, M11, M22)
    if s != OK:
        return s, 0.0
    work = 0.0
    rotors = np.empty(6)  # the rotors' wrench alone (the derivative adds the quad's force)
    if track:
        kernels.wrench_from_speeds(omega, mixer, rotors)
        work += taut_power(x, rotors, ext, p, fw)
    for i in range(n):
        xt[i] = x[i] + 0.5 * h * k1[i]
    if track:
        work += 2.0 * taut_power(xt, rotors, ext, p, fw)
    s = kernels.derivative(xt, omega, mixer, ext, p, k2, wrench, qdd, M11, M22)
    if s != OK:
        return s, 0.0
    for i in range(n):
        xt[i] = x[i] + 0.5 * h * k2[i]
    if track:
        work += 2.0 * taut_power(xt, rotors, ext, p, fw)
    s = kernels.derivative(xt, omega, mixer, ext, p, k3, wrench, qdd, M11, M22)
    if s != OK:
        return s, 0.0
    for i in range(n):
        xt[i] = x[i] + h * k3[i]
    if track:
        work += taut_power(xt, rotors, ext, p, fw)
    s = kernels.derivative(xt, omega, mixer, ext, p, k4, wrench, qdd, M11, M22)
    if s != OK:
        return s, 0.0
    for i in range(n):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not math.isfinite(out[i]):
            return NONFINITE, 0.0
    return OK, h / 6.0 * work


@_njit
def taut_tension(x, omega, mixer, ext, p):
    """(status, tension_n) at the taut state x for rotor speeds omega."""
    dx = np.empty(16)
    wrench = np.empty(6)
    qdd = np.empty(8)
    s = kernels.derivative(
        x, omega, mixer, ext, p, dx, wrench, qdd, np.empty((5, 5)), np.empty((3, 3))
    )
    return s, tension(x, qdd, ext, p)


@_njit
def slide(pos, vel, fh0, fh1, normal_n, mu, m, h, out_pos, out_vel):
    """Coulomb sliding on the ground over h s: implicit velocity update, always dissipative.

    The friction impulse (at most mu N h) opposes the trial velocity and stops it if it can.
    Returns the work of the applied horizontal force (fh0, fh1), J.
    """
    v0 = vel[0] + h * fh0 / m
    v1 = vel[1] + h * fh1 / m
    speed = math.hypot(v0, v1)
    dv = mu * max(normal_n, 0.0) * h / m
    scale = 0.0 if speed <= dv else 1.0 - dv / speed
    out_vel[0] = v0 * scale
    out_vel[1] = v1 * scale
    out_pos[0] = pos[0] + h * out_vel[0]
    out_pos[1] = pos[1] + h * out_vel[1]
    return fh0 * (out_pos[0] - pos[0]) + fh1 * (out_pos[1] - pos[1])


@_njit
def slack_advance(y, omega, mixer, ext, p, gp, flags, h, out, track):
    """One step of size h of the slack phase from y into out; returns (status, work_j)."""
    mP, mQ, g = p[0], p[1], p[3]
    wrench = np.empty(6)
    kernels.wrench_from_speeds(omega, mixer, wrench)
    fw = np.empty(3)
    work = 0.0
    if flags[F_QG] != 0:
        rotate(y[layout.B_PHI], y[layout.B_THETA], y[layout.B_PSI], wrench, fw)
        f0, f1, f2 = kernels.quad_force(ext, y[layout.B_VXQ], y[layout.B_VYQ], y[layout.B_VZQ])
        work += slide(
            y[layout.B_XQ : layout.B_ZQ],
            y[layout.B_VXQ : layout.B_VZQ],
            fw[0] + f0,
            fw[1] + f1,
            mQ * g - fw[2] - f2,
            gp[G_MU_Q],
            mQ,
            h,
            out[layout.B_XQ : layout.B_ZQ],
            out[layout.B_VXQ : layout.B_VZQ],
        )
        out[layout.B_ZQ] = y[layout.B_ZQ]
        out[layout.B_VZQ] = 0.0
        for i in range(3):
            out[layout.B_EULER + i] = y[layout.B_EULER + i]
            out[layout.B_EULER_RATES + i] = 0.0
    else:
        x16 = np.zeros(16)
        zero3 = np.zeros(3)
        M11 = np.empty((5, 5))
        M22 = np.empty((3, 3))
        fq = np.empty(8)
        s0 = y[: layout.B_PAYLOAD_POS]
        k1 = np.empty(12)
        k2 = np.empty(12)
        k3 = np.empty(12)
        k4 = np.empty(12)
        st = np.empty(12)
        s = quad_rates(s0, wrench, p, k1, x16, zero3, fw, M11, M22, fq, ext)
        if s != OK:
            return s, 0.0
        pw = 0.0
        if track:
            pw += body_power(s0, wrench, fw, ext)
        for i in range(12):
            st[i] = s0[i] + 0.5 * h * k1[i]
        if track:
            pw += 2.0 * body_power(st, wrench, fw, ext)
        s = quad_rates(st, wrench, p, k2, x16, zero3, fw, M11, M22, fq, ext)
        if s != OK:
            return s, 0.0
        for i in range(12):
            st[i] = s0[i] + 0.5 * h * k2[i]
        if track:
            pw += 2.0 * body_power(st, wrench, fw, ext)
        s = quad_rates(st, wrench, p, k3, x16, zero3, fw, M11, M22, fq, ext)
        if s != OK:
            return s, 0.0
        for i in range(12):
            st[i] = s0[i] + h * k3[i]
        if track:
            pw += body_power(st, wrench, fw, ext)
        s = quad_rates(st, wrench, p, k4, x16, zero3, fw, M11, M22, fq, ext)
        if s != OK:
            return s, 0.0
        for i in range(12):
            out[i] = s0[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        work += h / 6.0 * pw
    if flags[F_PG] != 0:
        work += slide(
            y[layout.B_XP : layout.B_ZP],
            y[layout.B_VXP : layout.B_VZP],
            ext[0],
            ext[1],
            mP * g - ext[2],
            gp[G_MU_P],
            mP,
            h,
            out[layout.B_XP : layout.B_ZP],
            out[layout.B_VXP : layout.B_VZP],
        )
        out[layout.B_ZP] = y[layout.B_ZP]
        out[layout.B_VZP] = 0.0
    else:
        # Constant force: the ballistic update is exact.
        for i in range(3):
            a = ext[i] / mP - (g if i == 2 else 0.0)
            out[layout.B_XP + i] = y[layout.B_XP + i] + h * y[layout.B_VXP + i] + 0.5 * h * h * a
            out[layout.B_VXP + i] = y[layout.B_VXP + i] + h * a
            work += ext[i] * (out[layout.B_XP + i] - y[layout.B_XP + i])
    for i in range(N_SLACK):
        if not math.isfinite(out[i]):
            return NONFINITE, 0.0
    return OK, work


@_njit
def cable_distance(y):
    """|xi_Q - xi_P| of the body state y, m."""
    return math.sqrt(
        (y[layout.B_XQ] - y[layout.B_XP]) ** 2
        + (y[layout.B_YQ] - y[layout.B_YP]) ** 2
        + (y[layout.B_ZQ] - y[layout.B_ZP]) ** 2
    )


@_njit
def slack_violation(y, p, gp, flags):
    """Bit set of violated constraints: 1 payload below ground, 2 quad below its gear height,
    4 cable longer than Lr."""
    v = 0
    if gp[G_ENABLED] != 0.0:
        if flags[F_PG] == 0 and y[layout.B_ZP] < 0.0:
            v |= 1
        if flags[F_QG] == 0 and y[layout.B_ZQ] < gp[G_GEAR]:
            v |= 2
    if cable_distance(y) > p[2]:
        v |= 4
    return v


@_njit
def lift_off(y, omega, mixer, ext, p, flags, st, step):
    """Release resting contacts whose normal force would turn negative; returns True if any.

    The index of the step (within the current call) is kept in st[S_QLIFT] / st[S_PLIFT]."""
    mP, mQ, g = p[0], p[1], p[3]
    released = False
    if flags[F_QG] != 0:
        wrench = np.empty(6)
        fw = np.empty(3)
        kernels.wrench_from_speeds(omega, mixer, wrench)
        rotate(y[layout.B_PHI], y[layout.B_THETA], y[layout.B_PSI], wrench, fw)
        fz = kernels.quad_force(ext, y[layout.B_VXQ], y[layout.B_VYQ], y[layout.B_VZQ])[2]
        if fw[2] + fz > mQ * g:
            flags[F_QG] = 0
            st[S_SINCE] = 0.0
            st[S_QLIFT] = step
            released = True
    if flags[F_PG] != 0 and ext[2] > mP * g:
        flags[F_PG] = 0
        st[S_PLIFT] = step
        released = True
    return released


@_njit
def slack_steps(y, omega_cmd, omega, mixer, ext, p, dt, n_steps, lag_tau, omega_max, ws, track):
    """Advance the slack state y in place by up to n_steps steps; stop before an event.

    At each step's start, resting contacts are released where the rotors (quad) or the external
    force (payload) would lift the body. If the step would put a body below the ground or
    stretch the cable beyond Lr, it is not taken: y stays at the step's start and EVENT is
    returned. Inputs are checked and saturated as in :func:`taut_steps`. Returns
    (status, steps_done).
    """
    if not (kernels._all_finite(omega_cmd) and kernels._all_finite(ext)):
        return NONFINITE_INPUT, 0
    cmd = np.empty(4)
    for i in range(4):
        cmd[i] = min(max(omega_cmd[i], 0.0), omega_max)
    gp = ws[W_GP:W_FLAGS]
    flags = ws[W_FLAGS:W_ST]
    st = ws[W_ST:W_CACHE]
    y_new = ws[W_PREV : W_PREV + N_SLACK]
    decay = math.exp(-dt / lag_tau) if lag_tau > 0.0 else 0.0
    for step in range(n_steps):
        for i in range(4):
            omega[i] = cmd[i] + (omega[i] - cmd[i]) * decay
        lift_off(y, omega, mixer, ext, p, flags, st, step)
        s, work = slack_advance(y, omega, mixer, ext, p, gp, flags, dt, y_new, track)
        if s != OK:
            return s, step
        if slack_violation(y_new, p, gp, flags) != 0:
            return EVENT, step
        for i in range(N_SLACK):
            y[i] = y_new[i]
        st[S_WORK] += work
        update_landed(flags, st, dt, gp)
    return OK, n_steps


@_njit
def slack_energy(y, p):
    """Kinetic plus potential energy of the body state y, J (same terms as eq. (2))."""
    mP, mQ, g, Ix, Iy, Iz = p[0], p[1], p[3], p[4], p[5], p[6]
    phi, theta = y[layout.B_PHI], y[layout.B_THETA]
    dphi, dtheta, dpsi = y[layout.B_DPHI], y[layout.B_DTHETA], y[layout.B_DPSI]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    wx = dphi - st * dpsi
    wy = cf * dtheta + sf * ct * dpsi
    wz = -sf * dtheta + cf * ct * dpsi
    kq = 0.5 * mQ * (y[layout.B_VXQ] ** 2 + y[layout.B_VYQ] ** 2 + y[layout.B_VZQ] ** 2)
    kr = 0.5 * (Ix * wx * wx + Iy * wy * wy + Iz * wz * wz)
    kp = 0.5 * mP * (y[layout.B_VXP] ** 2 + y[layout.B_VYP] ** 2 + y[layout.B_VZP] ** 2)
    return kq + kr + kp + g * (mQ * y[layout.B_ZQ] + mP * y[layout.B_ZP])
