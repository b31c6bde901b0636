"""The state layout: the one home of the plant's and the tracking law's state vectors.

Plant state (paper, eq. 9), world NWU (z up), body FLU, SI units::

    index  0    1     2    3     4    5     6      7       8     9
    name   xP   dxP   yP   dyP   zP   dzP   alpha  dalpha  beta  dbeta
    unit   m    m/s   m    m/s   m    m/s   rad    rad/s   rad   rad/s

    index  10   11    12     13      14   15
    name   phi  dphi  theta  dtheta  psi  dpsi
    unit   rad  rad/s rad    rad/s   rad  rad/s

(xP, yP, zP): payload position; (alpha, beta): cable angles, pi/2 and 0 when the payload
hangs straight below the quad (rho = [-sin b, -cos a cos b, sin a cos b], PAPER_NOTES.md);
(phi, theta, psi): Z-Y-X Euler angles of the quad. The generalized coordinates q are the
even entries, their rates the odd ones.

Tracking state (the law's ``ebar``, 19 entries): the 16 plant-state errors ``x_d - x`` in the
same order, then the integrals of the payload position errors (ixP, iyP, izP; m s).

Inputs: the four rotor speeds omega (rad/s) in the model's rotor order (paper: front, left,
rear, right for a '+' frame); :attr:`quadpayload.firmware_params.Airframe.model_order` maps
them to PX4's motor order from the ``CA_ROTOR{n}_PX/PY`` geometry.

Frames: MAVLink and PX4 use NED / FRD. Both conversions are the same fixed flip
``P = diag(1, -1, -1)``: ``p_nwu = P p_ned``, ``R_nwu_flu = P R_ned_frd P``, so the Euler
angles map as ``(phi, theta, psi)_paper = (roll, -pitch, -yaw)_ned``.
"""

from __future__ import annotations

import math

import numpy as np

#: Names of the 16 plant states, in order.
STATE_NAMES: tuple[str, ...] = (
    "xP", "dxP", "yP", "dyP", "zP", "dzP", "alpha", "dalpha", "beta", "dbeta",
    "phi", "dphi", "theta", "dtheta", "psi", "dpsi",
)  # fmt: skip
#: Unit of each plant state.
STATE_UNITS: tuple[str, ...] = (
    "m", "m/s", "m", "m/s", "m", "m/s", "rad", "rad/s", "rad", "rad/s",
    "rad", "rad/s", "rad", "rad/s", "rad", "rad/s",
)  # fmt: skip
N_STATES = len(STATE_NAMES)
#: Rotor speeds (rad/s), model rotor order.
N_INPUTS = 4
#: Names of the 19 tracking-error states: the plant errors, then the position integrals.
TRACKING_STATE_NAMES: tuple[str, ...] = (*STATE_NAMES, "ixP", "iyP", "izP")
N_INTEGRALS = 3
N_TRACKING = N_STATES + N_INTEGRALS

# Single entries.
XP, DXP, YP, DYP, ZP, DZP = 0, 1, 2, 3, 4, 5
ALPHA, DALPHA, BETA, DBETA = 6, 7, 8, 9
PHI, DPHI, THETA, DTHETA, PSI, DPSI = 10, 11, 12, 13, 14, 15
IXP, IYP, IZP = 16, 17, 18

# Index groups (tuples, so they index numpy arrays as lists do and stay immutable).
#: Payload position (xP, yP, zP), m: what the integrators integrate.
PAYLOAD_POSITION = (XP, YP, ZP)
#: Payload velocity, m/s.
PAYLOAD_VELOCITY = (DXP, DYP, DZP)
#: Cable angles (alpha, beta), rad.
CABLE_ANGLES = (ALPHA, BETA)
#: Cable angle rates, rad/s.
CABLE_RATES = (DALPHA, DBETA)
#: Euler angles (phi, theta, psi), rad.
EULER_ANGLES = (PHI, THETA, PSI)
#: Euler angle rates, rad/s.
EULER_RATES = (DPHI, DTHETA, DPSI)
#: Tilt (phi, theta), rad.
TILT = (PHI, THETA)
#: Generalized coordinates q (the even entries) and their rates q' (the odd ones).
COORDINATES = (XP, YP, ZP, ALPHA, BETA, PHI, THETA, PSI)
RATES = (DXP, DYP, DZP, DALPHA, DBETA, DPHI, DTHETA, DPSI)
#: Entries that are angles: their errors are wrapped to (-pi, pi].
ANGLES = (ALPHA, BETA, PHI, THETA, PSI)
#: Position-error integrals in the tracking state, m s.
INTEGRALS = (IXP, IYP, IZP)

#: The NED <-> NWU and FRD <-> FLU flip P = diag(1, -1, -1), as its diagonal.
P_FLIP = np.array([1.0, -1.0, -1.0])


def ned_to_nwu(v: np.ndarray) -> np.ndarray:
    """A 3-vector (or an array of them, last axis) from NED to NWU; the same map FRD -> FLU.

    The flip is its own inverse, so this is also NWU -> NED and FLU -> FRD.
    """
    return np.asarray(v, dtype=float) * P_FLIP


nwu_to_ned = ned_to_nwu
frd_to_flu = ned_to_nwu
flu_to_frd = ned_to_nwu


def euler_paper_from_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Paper Euler angles (phi, theta, psi) of an NED/FRD attitude (roll, pitch, yaw), rad."""
    return roll, -pitch, -yaw


def euler_ned_from_paper(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """NED/FRD (roll, pitch, yaw) of the paper's Euler angles (phi, theta, psi), rad."""
    return phi, -theta, -psi


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """W(phi, theta) of the paper's eq. (1): body rates (FLU) = W @ Euler-angle rates.

    Z-Y-X Euler angles; singular at theta = +-pi/2.
    """
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])
