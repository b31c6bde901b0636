"""An independent Newton-Euler model of the same system, written apart from the Lagrangian.

Quad: rigid body with the paper's rotor forces (eq. 4) at the hubs (eq. 5). Payload: point mass
on a massless rigid cable attached at the quad's centre, so the cable carries a pure tension T
along rho and exerts no moment on the quad. Used only by the tests to check the derived model.
"""

from __future__ import annotations

import numpy as np

from quadpayload.sim.plant.state import ALPHA, BETA, DALPHA, DBETA, PHI


def rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    cf, sf, ct, st, cp, sp = (
        np.cos(phi),
        np.sin(phi),
        np.cos(theta),
        np.sin(theta),
        np.cos(psi),
        np.sin(psi),
    )
    rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    return rz @ ry @ rx


def paper_body_wrench(omega, kF, kM, LQ):
    """Net force and moment in the body frame from eq. (4)-(5), paper rotor order."""
    e1, e2, e3 = np.eye(3)
    w2 = np.asarray(omega) ** 2
    forces = [kF * w2[i] * e3 for i in range(4)]
    forces[0] = forces[0] + kM * w2[0] * e2
    forces[1] = forces[1] + kM * w2[1] * e1
    forces[2] = forces[2] - kM * w2[2] * e2
    forces[3] = forces[3] - kM * w2[3] * e1
    arms = [LQ * e1, LQ * e2, -LQ * e1, -LQ * e2]
    F = sum(forces)
    tau = sum(np.cross(r, f) for r, f in zip(arms, forces, strict=True))
    return F, tau


def accelerations(x, omega, *, mP, mQ, Lr, g, inertia, kF, kM, LQ, ext=None):
    """q'' = [xP'', yP'', zP'', alpha'', beta'', phi'', theta'', psi''] by Newton-Euler."""
    ext = np.zeros(3) if ext is None else ext
    a, da, b, db = x[ALPHA], x[DALPHA], x[BETA], x[DBETA]
    phi, dphi, th, dth, psi, dpsi = x[PHI:]
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    rho = np.array([-sb, -ca * cb, sa * cb])
    rho_a = np.array([0.0, sa * cb, ca * cb])
    rho_b = np.array([-cb, ca * sb, -sa * sb])
    rho_aa = np.array([0.0, ca * cb, -sa * cb])
    rho_ab = np.array([0.0, -sa * sb, -ca * sb])
    rho_bb = np.array([sb, ca * cb, -sa * cb])
    drho = rho_a * da + rho_b * db

    R = rotation(phi, th, psi)
    F_b, tau_b = paper_body_wrench(omega, kF, kM, LQ)
    F_w = R @ F_b
    E3 = np.array([0.0, 0.0, 1.0])
    # Tension from the length constraint (d'' . rho = -Lr |rho'|^2 with d = Lr rho).
    inv_m = 1.0 / mQ + 1.0 / mP
    T = (F_w @ rho / mQ - ext @ rho / mP + Lr * drho @ drho) / inv_m
    acc_p = -g * E3 + (T * rho + ext) / mP
    acc_q = -g * E3 + (F_w - T * rho) / mQ
    # Cable angles from rho'' = (acc_q - acc_p) / Lr; rho_a and rho_b are orthogonal.
    r = (acc_q - acc_p) / Lr - (rho_aa * da**2 + 2 * rho_ab * da * db + rho_bb * db**2)
    dda = r @ rho_a / cb**2
    ddb = r @ rho_b

    # Euler's equations in the body frame, then Euler-angle accelerations.
    I = np.diag(inertia)
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    W = np.array([[1, 0, -st], [0, cf, sf * ct], [0, -sf, cf * ct]])
    dW_dphi = np.array([[0, 0, 0], [0, -sf, cf * ct], [0, -cf, -sf * ct]])
    dW_dth = np.array([[0, 0, -ct], [0, 0, -sf * st], [0, 0, -cf * st]])
    deta = np.array([dphi, dth, dpsi])
    Om = W @ deta
    dOm = np.linalg.solve(I, tau_b - np.cross(Om, I @ Om))
    dW = dW_dphi * dphi + dW_dth * dth
    ddeta = np.linalg.solve(W, dOm - dW @ deta)
    return np.concatenate([acc_p, [dda, ddb], ddeta])
