"""Kinematics of the paper's state in Python floats: the cable direction and its derivatives,
the attitude's rotation matrix and quaternion, angle wrapping.

Pure functions, shared by the vehicle's telemetry and sensor models; floats rather than numpy
arrays because they run per message, where numpy's per-call overhead on 3-vectors costs more
than the arithmetic. ``rho = [-sin b, -cos a cos b, sin a cos b]`` (NWU) points from the
payload to the attachment point (PAPER_NOTES.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def rho(alpha: float, beta: float) -> tuple[float, float, float]:
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    return -sb, -ca * cb, sa * cb


def rho_rate(alpha: float, beta: float, da: float, db: float) -> tuple[float, float, float]:
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    return -cb * db, sa * cb * da + ca * sb * db, ca * cb * da - sa * sb * db


def cable_direction(alpha: float, beta: float) -> np.ndarray:
    """rho (NWU), the unit vector from the payload to the attachment point."""
    return np.array(rho(alpha, beta))


def rho_accel(
    alpha: float, beta: float, da: float, db: float, dda: float, ddb: float
) -> tuple[float, float, float]:
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    s2 = da * da + db * db
    return (
        sb * db * db - cb * ddb,
        ca * cb * s2 - 2.0 * sa * sb * da * db + sa * cb * dda + ca * sb * ddb,
        -sa * cb * s2 - 2.0 * ca * sb * da * db + ca * cb * dda - sa * sb * ddb,
    )


def cable_direction_accel(
    alpha: float, beta: float, da: float, db: float, dda: float, ddb: float
) -> np.ndarray:
    """d^2(rho)/dt^2 (NWU), 1/s^2."""
    return np.array(rho_accel(alpha, beta, da, db, dda, ddb))


def rotation(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """The 9 entries of :func:`rotation_nwu_flu`, row by row."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (
        cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
        sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
        -st, ct * sf, ct * cf,
    )  # fmt: skip


def to_body(r: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R^T v for R given by :func:`rotation`: a world (NWU) vector in the body (FLU)."""
    return (
        r[0] * v[0] + r[3] * v[1] + r[6] * v[2],
        r[1] * v[0] + r[4] * v[1] + r[7] * v[2],
        r[2] * v[0] + r[5] * v[1] + r[8] * v[2],
    )


def rotation_nwu_flu(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body FLU -> world NWU."""
    return np.array(rotation(phi, theta, psi)).reshape(3, 3)


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """(w, x, y, z) of the Z-Y-X Euler angles (MAVLink convention, Hamilton)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
