"""The vehicle's sensor models (:mod:`quadpayload.sim.plant.sensing`) as compiled pieces of
:mod:`.sensed_loop_kernel`: the same expressions in the same order, on arrays.

:func:`estimate_sample` is :func:`~quadpayload.sim.plant.sensing.truth.truth_fields` and
:meth:`~quadpayload.sim.plant.sensing.estimate.EstimateModel.sample_of`;
:func:`cable_counts` is :meth:`~quadpayload.sim.plant.sensing.cable_encoder.CableEncoder.sample`;
:func:`due` is :meth:`~quadpayload.sim.plant.sensing.processes.RateSampler.due`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.sim.plant.state import ALPHA, BETA, PHI, PSI, THETA, XP, YP, ZP

#: Rate samplers (indices of the ``next_s`` / ``period_s`` arrays): the estimate model, the
#: ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU and ESC_STATUS streams, the encoder, the ESCs.
S_EST, S_ATT, S_LPN, S_IMU, S_ESC_STREAM, S_CABLE, S_ESC = 0, 1, 2, 3, 4, 5, 6

#: Indices of ``realism`` (the ``Realism`` fields the models read).
R_EST_LATENCY, R_POS_NOISE, R_POS_RW, R_VEL_NOISE, R_ATT_NOISE, R_ATT_RW = 0, 1, 2, 3, 4, 5
R_GYRO_NOISE, R_GYRO_RW, R_ACCEL_NOISE, R_ACCEL_RW = 6, 7, 8, 9
R_CABLE_LATENCY, R_CABLE_NOISE, R_CABLE_OFFSET_X, R_CABLE_OFFSET_Y = 10, 11, 12, 13
R_CABLE_CPR, R_ESC_NOISE, R_MOTOR_STEPS = 14, 15, 16
N_REALISM = 17

#: One estimate sample's row: time, position NED 3, velocity NED 3, Euler 3, rates FRD 3,
#: specific force FRD 3 (the fields of ``EstimateSample`` the streams send).
SAMPLE_WIDTH = 16
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)

_njit = numba.njit(cache=True, nogil=True)


@_njit
def due(next_s, period_s, i, now_s):
    """:meth:`RateSampler.due` of sampler ``i``."""
    if now_s + 1e-9 < next_s[i]:
        return False
    if next_s[i] == -math.inf or now_s - next_s[i] >= period_s[i]:
        next_s[i] = now_s + period_s[i]
    else:
        next_s[i] += period_s[i]
    return True


@_njit
def wrap_pi(a):
    """:func:`quadpayload.sim.plant.kinematics.wrap_pi`."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@_njit
def py_round(v):
    """Python's round() of a float (half to even), as a float."""
    return np.rint(v)


@_njit
def estimate_sample(tk, x, qdd, cable_m, gravity, realism, bias, nn, m, dt_s, row):
    """The estimate model's sample of the true state ``x`` (accelerations ``qdd``) at ``tk``
    into ``row``; ``bias`` (position, attitude, gyro, accel: 12) walks on over ``dt_s``;
    ``nn`` and ``m`` the estimate's and the IMU's standard normals of this sample."""
    # quad_truth -> truth_fields
    a_, b_, da, db = x[ALPHA], x[ALPHA + 2], x[ALPHA + 1], x[ALPHA + 3]
    sa, ca, sb, cb = math.sin(a_), math.cos(a_), math.sin(b_), math.cos(b_)
    r0, r1, r2 = -sb, -ca * cb, sa * cb
    v0, v1, v2 = -cb * db, sa * cb * da + ca * sb * db, ca * cb * da - sa * sb * db
    dda, ddb = qdd[3], qdd[4]
    s2 = da * da + db * db
    c0 = sb * db * db - cb * ddb
    c1 = ca * cb * s2 - 2.0 * sa * sb * da * db + sa * cb * dda + ca * sb * ddb
    c2 = -sa * cb * s2 - 2.0 * ca * sb * da * db + ca * cb * dda - sa * sb * ddb
    L = cable_m
    pos0, pos1, pos2 = x[XP] + L * r0, -(x[YP] + L * r1), -(x[ZP] + L * r2)
    vel0, vel1, vel2 = x[1] + L * v0, -(x[3] + L * v1), -(x[5] + L * v2)
    phi, theta, psi = x[PHI], x[THETA], x[PSI]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    eu0, eu1, eu2 = phi, -theta, wrap_pi(-psi)
    dphi, dtheta, dpsi = x[PHI + 1], x[THETA + 1], x[PSI + 1]
    w0 = dphi - st * dpsi
    w1 = -(cf * dtheta + sf * ct * dpsi)
    w2 = -(-sf * dtheta + cf * ct * dpsi)
    R0, R1, R2 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    R3, R4, R5 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    R6, R7, R8 = -st, ct * sf, ct * cf
    g0, g1, g2 = qdd[0] + L * c0, qdd[1] + L * c1, qdd[2] + L * c2 + gravity
    f0 = R0 * g0 + R3 * g1 + R6 * g2
    f1 = -(R1 * g0 + R4 * g1 + R7 * g2)
    f2 = -(R2 * g0 + R5 * g1 + R8 * g2)
    # EstimateModel.sample_of
    sq = math.sqrt(dt_s)
    kp, ka = realism[R_POS_RW] * sq, realism[R_ATT_RW] * sq
    kg, kf = realism[R_GYRO_RW] * sq, realism[R_ACCEL_RW] * sq
    for i in range(3):
        bias[i] += kp * nn[9 + i]
    for i in range(3):
        bias[3 + i] += ka * nn[12 + i]
    for i in range(3):
        bias[6 + i] += kg * m[6 + i]
    for i in range(3):
        bias[9 + i] += kf * m[9 + i]
    s_p, s_v, s_a = realism[R_POS_NOISE], realism[R_VEL_NOISE], realism[R_ATT_NOISE]
    s_g, s_f = realism[R_GYRO_NOISE], realism[R_ACCEL_NOISE]
    row[0] = tk
    row[1] = pos0 + bias[0] + s_p * nn[0]
    row[2] = pos1 + bias[1] + s_p * nn[1]
    row[3] = pos2 + bias[2] + s_p * nn[2]
    row[4] = vel0 + s_v * nn[3]
    row[5] = vel1 + s_v * nn[4]
    row[6] = vel2 + s_v * nn[5]
    row[7] = eu0 + bias[3] + s_a * nn[6]
    row[8] = eu1 + bias[4] + s_a * nn[7]
    row[9] = wrap_pi(eu2 + bias[5] + s_a * nn[8])
    row[10] = w0 + s_g * m[0]
    row[11] = w1 + s_g * m[1]
    row[12] = w2 + s_g * m[2]
    row[13] = f0 + bias[9] + s_f * m[3]
    row[14] = f1 + bias[10] + s_f * m[4]
    row[15] = f2 + bias[11] + s_f * m[5]


@_njit
def cable_counts(x, realism, noise_x, noise_y, cpr, cq):
    """The encoder's sample of the true state ``x``: the counts into ``cq[1:3]`` (the caller
    stamps ``cq[0]``); False if the cable's direction is degenerate. ``noise_x``, ``noise_y``
    the sample's standard normals (used only with the encoder's noise on)."""
    phi, theta, psi = x[PHI], x[THETA], x[PSI]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    R0, R1, R2 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    R3, R4, R5 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    R6, R7, R8 = -st, ct * sf, ct * cf
    sa, ca = math.sin(x[ALPHA]), math.cos(x[ALPHA])
    sb, cb = math.sin(x[BETA]), math.cos(x[BETA])
    d0, d1, d2 = sb, ca * cb, -sa * cb
    fwd = R0 * d0 + R3 * d1 + R6 * d2
    left = R1 * d0 + R4 * d1 + R7 * d2
    up = R2 * d0 + R5 * d1 + R8 * d2
    dx_, dy_, dz_ = fwd, -left, -up
    nrm = math.sqrt(dx_ * dx_ + dy_ * dy_ + dz_ * dz_)
    if not (nrm > 0 and math.isfinite(nrm)):
        return False
    ax = math.atan2(-dy_, dz_)
    ay = math.asin(min(1.0, max(-1.0, dx_ / nrm)))
    ax += realism[R_CABLE_OFFSET_X]
    ay += realism[R_CABLE_OFFSET_Y]
    if realism[R_CABLE_NOISE] > 0:
        ax += realism[R_CABLE_NOISE] * noise_x
        ay += realism[R_CABLE_NOISE] * noise_y
    for c, ang in ((1, ax), (2, ay)):
        a = (ang + math.pi) % (2.0 * math.pi) - math.pi
        cnt = int(py_round(a * cpr / (2.0 * math.pi)))
        cq[c] = cnt - cpr if cnt >= cpr // 2 else cnt
    return True
