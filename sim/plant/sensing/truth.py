"""What the sensor models read: the quad's exact state in MAVLink's frames, from the plant's.

The vehicle derives the same quantities for its telemetry (:mod:`quadpayload.sim.vehicle.
telemetry`, from the same :mod:`quadpayload.sim.plant.kinematics`); the bridge's campaigns
call :func:`quad_truth` to feed the models of :mod:`.estimate` without a vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from quadpayload.sim.plant.kinematics import (
    wrap_pi,
)
from quadpayload.sim.plant.sensing.estimate import QuadTruth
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
    Q_ALPHA,
    Q_BETA,
    Q_XP,
    Q_YP,
    Q_ZP,
    THETA,
    XP,
    YP,
    ZP,
)


def quad_truth(
    time_s: float,
    x: Sequence[float],
    qdd: Sequence[float],
    cable_length_m: float,
    gravity_m_s2: float,
) -> QuadTruth:
    """The quad's exact position, velocity (NED), attitude (MAVLink Euler), body rates and
    specific force (FRD) at plant state ``x`` (16) with generalized accelerations ``qdd`` (8).

    In Python floats: it runs at every sensor sample of every campaign run.
    """
    fields = truth_fields([float(v) for v in x], [float(v) for v in qdd], cable_length_m,
                          gravity_m_s2)  # fmt: skip
    return QuadTruth(time_s, *fields[:5])


def truth_fields(
    x: list[float], q: list[float], L: float, g: float
) -> tuple[tuple[float, ...], ...]:
    """(position NED, velocity NED, Euler, rates FRD, specific force FRD, rotation) of the quad
    in one pass: the expressions of :mod:`quadpayload.sim.plant.kinematics` (rho and its
    derivatives, the body-to-world rotation row by row) with each sine computed once.

    ``x`` and ``q`` as Python float lists (16 and 8); ``L`` the cable length, m; ``g``
    gravity, m/s^2. The vehicle's telemetry snapshot stores these same values
    (:func:`quadpayload.sim.vehicle.sensors.suite.sensor_truth`).
    """
    a, b, da, db = x[ALPHA], x[BETA], x[DALPHA], x[DBETA]
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    # rho, rho', rho''
    r0, r1, r2 = -sb, -ca * cb, sa * cb
    v0, v1, v2 = -cb * db, sa * cb * da + ca * sb * db, ca * cb * da - sa * sb * db
    dda, ddb = q[Q_ALPHA], q[Q_BETA]
    s2 = da * da + db * db
    c0 = sb * db * db - cb * ddb
    c1 = ca * cb * s2 - 2.0 * sa * sb * da * db + sa * cb * dda + ca * sb * ddb
    c2 = -sa * cb * s2 - 2.0 * ca * sb * da * db + ca * cb * dda - sa * sb * ddb
    pos = (x[XP] + L * r0, -(x[YP] + L * r1), -(x[ZP] + L * r2))
    vel = (x[DXP] + L * v0, -(x[DYP] + L * v1), -(x[DZP] + L * v2))
    phi, theta, psi = x[PHI], x[THETA], x[PSI]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    euler = (phi, -theta, wrap_pi(-psi))
    dphi, dtheta, dpsi = x[DPHI], x[DTHETA], x[DPSI]
    rates = (
        dphi - st * dpsi,
        -(cf * dtheta + sf * ct * dpsi),
        -(-sf * dtheta + cf * ct * dpsi),
    )
    rot = (
        cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
        sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
        -st, ct * sf, ct * cf,
    )  # fmt: skip
    w0, w1, w2 = q[Q_XP] + L * c0, q[Q_YP] + L * c1, q[Q_ZP] + L * c2 + g
    force = (
        rot[0] * w0 + rot[3] * w1 + rot[6] * w2,
        -(rot[1] * w0 + rot[4] * w1 + rot[7] * w2),
        -(rot[2] * w0 + rot[5] * w1 + rot[8] * w2),
    )
    return pos, vel, euler, rates, force, rot
