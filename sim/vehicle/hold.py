"""The vehicle's onboard fallback controller (Hold and Land): LQR with integral action.

Designed from the same plant model the physics runs: the hover linearization
(:func:`quadpayload.sim.plant.model.linearize`), augmented with the integral of the payload position
error, solved as a continuous-time LQR with scipy. It lives in ``sim`` because the vehicle must not
import the bridge.

The linearization is taken at yaw 0. To hold another heading psi_r the controller works in
the world frame turned by psi_r about z: positions, velocities and the cable direction rho
are rotated by Rz(-psi_r), psi becomes psi - psi_r, phi and theta are unchanged (Z-Y-X
angles), and alpha, beta are recovered from the rotated rho. This is exact, so one gain
serves every heading. Control law (model rotor order, rad/s)::

    omega = u0 - K [x' - x_ref; integral(p_P' - p_ref')]

with anti-windup: the integral stops while any rotor command saturates.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from quadpayload.firmware_params import ModelError
from quadpayload.sim.plant.model import Plant, linearize
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    DALPHA,
    DBETA,
    DXP,
    DYP,
    DZP,
    N_INPUTS,
    N_STATES,
    N_TRACKING,
    PAYLOAD_POSITION,
    PSI,
    XP,
    YP,
    ZP,
)

log = logging.getLogger(__name__)

#: LQR state weights on [x (16); integral of payload position (3)].
_Q_DIAG = np.array(
    [
        20.0,
        4.0,
        20.0,
        4.0,
        40.0,
        6.0,  # payload position, velocity
        4.0,
        0.5,
        4.0,
        0.5,  # cable angles, rates
        2.0,
        0.1,
        2.0,
        0.1,
        4.0,
        0.2,  # attitude, Euler-angle rates
        5.0,
        5.0,
        10.0,  # integral of payload position error
    ]
)
#: LQR input weight per (rad/s)^2.
_R_WEIGHT = 2e-5
#: Landing descent speed of the payload setpoint, m/s (PX4 MPC_LAND_SPEED default).
LAND_SPEED_M_S = 0.7


@dataclass(frozen=True)
class HoldGain:
    """An LQR gain for hovering (designed at yaw 0, used at any heading).

    Attributes
    ----------
    K
        4 x 19 gain on [x - x_ref; integral of payload position error].
    u0
        Hover rotor speeds, rad/s (model order).
    closed_loop_eigs
        Eigenvalues of the linearized closed loop (all with negative real part).
    """

    K: np.ndarray
    u0: np.ndarray
    closed_loop_eigs: np.ndarray


def rotate_state_yaw(x: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The state seen from the world frame turned by ``yaw_rad`` about z (exact).

    Positions, velocities and the cable direction are rotated by Rz(-yaw); psi is shifted;
    phi, theta and their rates are unchanged.
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = np.array(x, dtype=float)
    out[XP], out[YP] = c * x[XP] + s * x[YP], -s * x[XP] + c * x[YP]
    out[DXP], out[DYP] = c * x[DXP] + s * x[DYP], -s * x[DXP] + c * x[DYP]
    a, b, da, db = x[ALPHA], x[BETA], x[DALPHA], x[DBETA]
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    rho = (-sb, -ca * cb, sa * cb)
    drho = (-cb * db, sa * cb * da + ca * sb * db, ca * cb * da - sa * sb * db)
    rx, ry = c * rho[0] + s * rho[1], -s * rho[0] + c * rho[1]
    drx, dry = c * drho[0] + s * drho[1], -s * drho[0] + c * drho[1]
    rz, drz = rho[2], drho[2]
    b2 = math.asin(max(-1.0, min(1.0, -rx)))
    a2 = math.atan2(rz, -ry)
    cb2 = math.cos(b2)
    out[BETA] = b2
    out[DBETA] = -drx / cb2 if cb2 > 1e-9 else 0.0
    out[ALPHA] = a2
    den = ry * ry + rz * rz
    out[DALPHA] = (-ry * drz + rz * dry) / den if den > 1e-12 else 0.0
    out[PSI] = x[PSI] - yaw_rad
    return out


def design_hold_gain(plant: Plant) -> HoldGain:
    """LQR with integral action on the payload position, for hover (any heading).

    Raises
    ------
    ModelError
        If the Riccati equation has no stabilizing solution for this airframe.
    """
    lin = linearize(plant)
    A, B = lin.A, lin.B
    n = N_TRACKING
    Aa = np.zeros((n, n))
    Aa[:N_STATES, :N_STATES] = A
    for k, idx in enumerate(PAYLOAD_POSITION):
        Aa[N_STATES + k, idx] = 1.0
    Ba = np.zeros((n, N_INPUTS))
    Ba[:N_STATES] = B
    Q = np.diag(_Q_DIAG)
    R = _R_WEIGHT * np.eye(N_INPUTS)
    try:
        P = scipy.linalg.solve_continuous_are(Aa, Ba, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ModelError(
            f"no stabilizing hold controller for this airframe ({exc}); check the QP_* and "
            "CA_ROTOR* parameters"
        ) from None
    K = np.linalg.solve(R, Ba.T @ P)
    eigs = np.linalg.eigvals(Aa - Ba @ K)
    if not np.all(eigs.real < 0):
        raise ModelError("the hold controller's closed loop is unstable; check the airframe")
    return HoldGain(K, lin.u0.copy(), eigs)


class HoldController:
    """Holds the payload at a setpoint (Hold), or lowers it at a fixed speed (Land).

    Parameters
    ----------
    gain
        From :func:`design_hold_gain` for the current plant.
    omega_max_rad_s
        Rotor speed limit, rad/s.
    setpoint_nwu_m
        Payload position to hold, m (NWU, paper frame).
    yaw_rad
        Heading to hold (psi, paper frame).
    """

    def __init__(
        self,
        gain: HoldGain,
        omega_max_rad_s: float,
        setpoint_nwu_m: np.ndarray,
        yaw_rad: float,
    ) -> None:
        self.gain = gain
        self.omega_max = float(omega_max_rad_s)
        self.setpoint = np.array(setpoint_nwu_m, dtype=float)
        self.yaw_rad = float(yaw_rad)
        self.descent_m_s = 0.0
        self.floor_m = -math.inf
        self.climb_m_s = 0.0
        self.ceiling_m = math.inf
        self.integral = np.zeros(3)
        self._cos, self._sin = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        self._ref = np.zeros(N_STATES)
        self._ref[ALPHA] = math.pi / 2
        self._e = np.zeros(N_TRACKING)

    def start_descent(self, speed_m_s: float, floor_m: float) -> None:
        """Lower the setpoint at ``speed_m_s`` down to payload altitude ``floor_m`` (Land)."""
        self.descent_m_s = float(speed_m_s)
        self.floor_m = float(floor_m)

    def start_climb(self, speed_m_s: float, ceiling_m: float) -> None:
        """Raise the setpoint at ``speed_m_s`` up to payload altitude ``ceiling_m`` (Takeoff)."""
        self.climb_m_s = float(speed_m_s)
        self.ceiling_m = float(ceiling_m)

    @property
    def descending(self) -> bool:
        return self.descent_m_s > 0 and self.setpoint[2] > self.floor_m

    @property
    def climbing(self) -> bool:
        return self.climb_m_s > 0 and self.setpoint[2] < self.ceiling_m

    def command(self, x: np.ndarray, dt_s: float) -> np.ndarray:
        """Rotor speeds (rad/s, model order, within [0, omega_max]) for state ``x``."""
        if self.descent_m_s > 0:
            self.setpoint[2] = max(self.floor_m, self.setpoint[2] - self.descent_m_s * dt_s)
        elif self.climb_m_s > 0:
            self.setpoint[2] = min(self.ceiling_m, self.setpoint[2] + self.climb_m_s * dt_s)
        c, s = self._cos, self._sin
        xr = rotate_state_yaw(x, self.yaw_rad)
        ref = self._ref
        sx, sy, sz = self.setpoint
        ref[XP], ref[YP], ref[ZP] = c * sx + s * sy, -s * sx + c * sy, sz
        ref[DZP] = (
            -self.descent_m_s if self.descending else (self.climb_m_s if self.climbing else 0.0)
        )
        e = self._e
        e[:N_STATES] = xr - ref
        e[PSI] = math.remainder(e[PSI], 2.0 * math.pi)
        e[N_STATES:] = self.integral
        omega = self.gain.u0 - self.gain.K @ e
        if omega.min() >= 0.0 and omega.max() <= self.omega_max:
            self.integral += e[PAYLOAD_POSITION] * dt_s
        return np.clip(omega, 0.0, self.omega_max)
