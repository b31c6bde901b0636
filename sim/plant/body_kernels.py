"""Compiled (numba) kernels of the quad as a free rigid body: its rotation, the power of its
rotors (and of its drag), and its 12-state derivative while the cable is slack.

Split from :mod:`quadpayload.sim.plant.cable_kernels`, which steps the hybrid cable with them.
"""

from __future__ import annotations

import math

import numba

from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.kernels import OK, SINGULAR

_njit = numba.njit(cache=True, nogil=True)


@_njit
def rotate(phi, theta, psi, v, out):
    """out = R(phi, theta, psi) v, Z-Y-X Euler angles, body FLU -> world NWU."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    out[0] = cp * ct * v[0] + (cp * st * sf - sp * cf) * v[1] + (cp * st * cf + sp * sf) * v[2]
    out[1] = sp * ct * v[0] + (sp * st * sf + cp * cf) * v[1] + (sp * st * cf - cp * sf) * v[2]
    out[2] = -st * v[0] + ct * sf * v[1] + ct * cf * v[2]


@_njit
def rotor_power(phi, theta, psi, dphi, dtheta, dpsi, vq0, vq1, vq2, wrench, fw):
    """Power of the rotor wrench on the quad, W: F_world . v_Q + tau_body . Omega_body."""
    rotate(phi, theta, psi, wrench, fw)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    wx = dphi - st * dpsi
    wy = cf * dtheta + sf * ct * dpsi
    wz = -sf * dtheta + cf * ct * dpsi
    return (
        fw[0] * vq0 + fw[1] * vq1 + fw[2] * vq2 + wrench[3] * wx + wrench[4] * wy + wrench[5] * wz
    )


@_njit
def quad_rates(s, wrench, p, ds, x16, zero3, fw, M11, M22, fq, ext):
    """Derivative of the quad's 12 rigid-body states s = [pos, vel, euler, euler rates]
    (the quad's drag added, if ``ext`` has it: :func:`.kernels.quad_force`)."""
    mQ, g = p[1], p[3]
    if abs(math.cos(s[7])) < kernels.SINGULAR_COS:
        return SINGULAR
    # The attitude block of M(q) q'' = f does not involve the cable coordinates; evaluate it
    # with the cable hanging so that the generated code gives M22 and f[5:8] unchanged.
    x16[6] = 0.5 * math.pi
    for i in range(6):
        x16[10 + i] = s[6 + (i // 2) + 3 * (i % 2)]
    kernels.mass_and_forces(x16, wrench, zero3, p, M11, M22, fq)
    b = fq[5:8]
    if not kernels._cholesky_solve(M22, b, 3):
        return SINGULAR
    rotate(s[6], s[7], s[8], wrench, fw)
    if ext.shape[0] >= 7:
        f0, f1, f2 = kernels.quad_force(ext, s[3], s[4], s[5])
        fw[0] += f0
        fw[1] += f1
        fw[2] += f2
    for i in range(3):
        ds[i] = s[3 + i]
        ds[3 + i] = fw[i] / mQ
        ds[6 + i] = s[9 + i]
        ds[9 + i] = b[i]
    ds[5] -= g
    return OK


@_njit
def body_power(s, wrench, fw, ext):
    """Power of the rotors and of the quad's drag (if ``ext`` has it) on the quad's rigid-body
    state s = [pos, vel, euler, euler rates], W."""
    f0, f1, f2 = kernels.quad_force(ext, s[3], s[4], s[5])
    f = f0 * s[3] + f1 * s[4] + f2 * s[5]
    return f + rotor_power(s[6], s[7], s[8], s[9], s[10], s[11], s[3], s[4], s[5], wrench, fw)
