"""The filter's first state, from one reading of each required sensor."""

from __future__ import annotations

import math

import numpy as np

from quadpayload.bridge.estimation import kernels as k
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    CABLE_ANGLES,
    CABLE_RATES,
    DPHI,
    DPSI,
    DTHETA,
    EULER_ANGLES,
    N_STATES,
    PAYLOAD_POSITION,
    PAYLOAD_VELOCITY,
    PHI,
    PSI,
    THETA,
    euler_rate_matrix,
    frd_to_flu,
)


def initial_state(
    quad_pos: np.ndarray,
    quad_vel: np.ndarray,
    euler: np.ndarray,
    body_rates: np.ndarray,
    cable: np.ndarray | None,
    cable_length_m: float,
    position_std_m: float = 0.0,
    velocity_std_m_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(x0, P0) from one reading of each: the cable direction from the encoder angles rotated
    by the attitude (hanging straight down without a sensor), the payload L below along it,
    cable rates zero; P0 generous enough for the first updates to pull it in, and at least
    as wide as the first position and velocity readings' own noise (``position_std_m``,
    ``velocity_std_m_s``: a decimetre-grade position must not start a centimetre sure)."""
    phi, theta, psi = (float(v) for v in euler)
    x = np.zeros(N_STATES)
    x[PHI], x[THETA], x[PSI] = phi, theta, psi
    x[DPHI], x[DTHETA], x[DPSI] = np.linalg.solve(
        euler_rate_matrix(phi, theta), np.asarray(body_rates, dtype=float)
    )
    if cable is not None:
        ax, ay = float(cable[0]), float(cable[1])
        d_frd = np.array([math.sin(ay), -math.sin(ax) * math.cos(ay), math.cos(ax) * math.cos(ay)])
        rho = -(rotation(phi, theta, psi) @ frd_to_flu(d_frd))
        beta = math.asin(max(-1.0, min(1.0, -rho[0])))
        alpha = math.atan2(rho[2], -rho[1])
    else:
        rho = np.array([0.0, 0.0, 1.0])
        alpha, beta = math.pi / 2, 0.0
    x[ALPHA], x[BETA] = alpha, beta
    x[list(PAYLOAD_POSITION)] = np.asarray(quad_pos, dtype=float) - cable_length_m * rho
    x[list(PAYLOAD_VELOCITY)] = np.asarray(quad_vel, dtype=float)
    angle_std = 0.02 if cable is not None else 0.1
    std = np.empty(N_STATES)
    std[list(PAYLOAD_POSITION)] = max(0.05, 2.0 * position_std_m)
    std[list(PAYLOAD_VELOCITY)] = max(0.2, 2.0 * velocity_std_m_s)
    std[list(CABLE_ANGLES)] = angle_std
    std[list(CABLE_RATES)] = 0.3
    std[list(EULER_ANGLES)] = (0.02, 0.02, 0.05)
    std[[DPHI, DTHETA, DPSI]] = 0.1
    P = np.diag(std**2)
    # The payload position inherits the cable angle's uncertainty through L.
    for i_pos in PAYLOAD_POSITION[:2]:
        P[i_pos, i_pos] += (cable_length_m * angle_std) ** 2
    return x, P


def rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body FLU -> world NWU."""
    R = np.empty((3, 3))
    k._rotation(phi, theta, psi, R)
    return R
