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

# Index groups: read-only integer arrays, so ``x[PAYLOAD_POSITION]`` picks the entries of a
# state vector (``x[:, PAYLOAD_POSITION]`` of a trajectory), as a list would; a tuple would index
# dimensions instead.


def _group(*indices: int) -> np.ndarray:
    g = np.array(indices, dtype=np.intp)
    g.flags.writeable = False
    return g


#: Payload position (xP, yP, zP), m: what the integrators integrate.
PAYLOAD_POSITION = _group(XP, YP, ZP)
#: Payload velocity, m/s.
PAYLOAD_VELOCITY = _group(DXP, DYP, DZP)
#: Cable angles (alpha, beta), rad.
CABLE_ANGLES = _group(ALPHA, BETA)
#: Cable angle rates, rad/s.
CABLE_RATES = _group(DALPHA, DBETA)
#: Euler angles (phi, theta, psi), rad.
EULER_ANGLES = _group(PHI, THETA, PSI)
#: Euler angle rates, rad/s.
EULER_RATES = _group(DPHI, DTHETA, DPSI)
#: Tilt (phi, theta), rad.
TILT = _group(PHI, THETA)
#: Tilt rates (dphi, dtheta), rad/s.
TILT_RATES = _group(DPHI, DTHETA)
#: Generalized coordinates q (the even entries) and their rates q' (the odd ones).
COORDINATES = _group(XP, YP, ZP, ALPHA, BETA, PHI, THETA, PSI)
RATES = _group(DXP, DYP, DZP, DALPHA, DBETA, DPHI, DTHETA, DPSI)
#: Entries that are angles: their errors are wrapped to (-pi, pi].
ANGLES = _group(ALPHA, BETA, PHI, THETA, PSI)
#: Rates of the angles, rad/s.
ANGLE_RATES = _group(DALPHA, DBETA, DPHI, DTHETA, DPSI)
#: Position-error integrals in the tracking state, m s.
INTEGRALS = _group(IXP, IYP, IZP)

# The generalized coordinates q (and q', q''): 8 entries, x[COORDINATES] in that order.
N_COORDINATES = len(COORDINATES)
Q_XP, Q_YP, Q_ZP, Q_ALPHA, Q_BETA, Q_PHI, Q_THETA, Q_PSI = range(N_COORDINATES)
#: Payload position in q, m.
Q_PAYLOAD_POSITION = _group(Q_XP, Q_YP, Q_ZP)
#: Cable angles (alpha, beta) in q, rad.
Q_CABLE_ANGLES = _group(Q_ALPHA, Q_BETA)
#: Euler angles (phi, theta, psi) in q, rad.
Q_EULER_ANGLES = _group(Q_PHI, Q_THETA, Q_PSI)
# The free-body state y of the slack-cable phase (18; quad and payload as two bodies, world
# NWU, body FLU, SI), :mod:`quadpayload.sim.plant.cable_kernels`:
#   [xQ, yQ, zQ, vxQ, vyQ, vzQ, phi, theta, psi, dphi, dtheta, dpsi, xP, yP, zP, vxP, vyP, vzP]
N_BODY_STATES = 18
B_XQ, B_YQ, B_ZQ, B_VXQ, B_VYQ, B_VZQ = range(0, 6)
B_PHI, B_THETA, B_PSI, B_DPHI, B_DTHETA, B_DPSI = range(6, 12)
B_XP, B_YP, B_ZP, B_VXP, B_VYP, B_VZP = range(12, 18)
#: Start of each 3-block (the compiled kernels index from these).
B_QUAD_POS, B_QUAD_VEL, B_EULER, B_EULER_RATES, B_PAYLOAD_POS, B_PAYLOAD_VEL = range(0, 18, 3)
#: The blocks as slices (views of y), m, m/s, rad, rad/s, m, m/s.
BODY_QUAD_POSITION = slice(B_QUAD_POS, B_QUAD_POS + 3)
BODY_QUAD_VELOCITY = slice(B_QUAD_VEL, B_QUAD_VEL + 3)
BODY_EULER_ANGLES = slice(B_EULER, B_EULER + 3)
BODY_EULER_RATES = slice(B_EULER_RATES, B_EULER_RATES + 3)
BODY_PAYLOAD_POSITION = slice(B_PAYLOAD_POS, B_PAYLOAD_POS + 3)
BODY_PAYLOAD_VELOCITY = slice(B_PAYLOAD_VEL, B_PAYLOAD_VEL + 3)

#: The NED <-> NWU and FRD <-> FLU flip P = diag(1, -1, -1), as its diagonal.
P_FLIP = np.array([1.0, -1.0, -1.0])


def ned_to_nwu(v: np.ndarray) -> np.ndarray:
    """A 3-vector (or an array of them, last axis) from NED to NWU; the same map FRD -> FLU.

    The flip is its own inverse, so this is also NWU -> NED and FLU -> FRD.
    """
    return np.asarray(v, dtype=float) * P_FLIP


nwu_to_ned = ned_to_nwu


def flip3(v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """P (v0, v1, v2) of one vector in Python floats: NED <-> NWU, FRD <-> FLU.

    The per-message paths (the vehicle's telemetry) work in floats, where numpy's per-call
    overhead on a 3-vector costs more than the arithmetic.
    """
    return v0, -v1, -v2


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
