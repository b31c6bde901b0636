"""What the sensor models read: the quad's exact state in MAVLink's frames, from the plant's.

The vehicle derives the same quantities for its telemetry (:mod:`quadpayload.sim.vehicle.
telemetry`, from the same :mod:`quadpayload.sim.plant.kinematics`); the bridge's campaigns
call :func:`quad_truth` to feed the models of :mod:`.estimate` without a vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from quadpayload.sim.plant.kinematics import (
    rho,
    rho_accel,
    rho_rate,
    rotation,
    to_body,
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
    euler_ned_from_paper,
    flip3,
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
    x = [float(v) for v in x]
    q = [float(v) for v in qdd]
    L = cable_length_m
    a, b, da, db = x[ALPHA], x[BETA], x[DALPHA], x[DBETA]
    r0, r1, r2 = rho(a, b)
    d0, d1, d2 = rho_rate(a, b, da, db)
    c0, c1, c2 = rho_accel(a, b, da, db, q[Q_ALPHA], q[Q_BETA])
    pos = flip3(x[XP] + L * r0, x[YP] + L * r1, x[ZP] + L * r2)
    vel = flip3(x[DXP] + L * d0, x[DYP] + L * d1, x[DZP] + L * d2)
    roll, pitch, yaw = euler_ned_from_paper(x[PHI], x[THETA], x[PSI])
    sf, cf = math.sin(x[PHI]), math.cos(x[PHI])
    st, ct = math.sin(x[THETA]), math.cos(x[THETA])
    dphi, dtheta, dpsi = x[DPHI], x[DTHETA], x[DPSI]
    rates = flip3(dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi)
    rot = rotation(x[PHI], x[THETA], x[PSI])
    acc = (q[Q_XP] + L * c0, q[Q_YP] + L * c1, q[Q_ZP] + L * c2 + gravity_m_s2)
    force = flip3(*to_body(rot, acc))
    return QuadTruth(time_s, pos, vel, (roll, pitch, wrap_pi(yaw)), rates, force)
