"""Ground and cable contact: parameters and the impulses at the instants of contact.

Pure functions of arrays (world NWU, z up, SI). They are applied by
:mod:`quadpayload.sim.plant.hybrid` at the located event instants; every one of them conserves or
removes kinetic energy, never adds it. See docs/ground.md for the model and its limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.firmware_params import ModelError
from quadpayload.firmware_params.validate import check_positive


class ContactError(ModelError):
    """A state or parameter the hybrid cable/ground model cannot accept."""


@dataclass(frozen=True)
class GroundParams:
    """Flat ground at z = 0 (world, z up) for quad and payload.

    Attributes
    ----------
    gear_height_m
        Height of the quad's centre above its landing-gear contact point, m; the gear is one
        point directly below the centre (world vertical), so the quad rests at
        zQ = gear_height_m.
    friction_quad
        Coulomb friction coefficient between landing gear and ground (dimensionless).
    friction_payload
        Coulomb friction coefficient between payload and ground (dimensionless).
    tension_eps_n
        The cable goes slack when the taut model's tension falls below -tension_eps_n, N; a
        tiny band so that rounding in free fall (tension ~ 1e-15 N) does not chatter.
    landed_enter_s
        The landed detector sets after the quad has rested this long, s.
    landed_exit_s
        The landed detector clears after the quad has been airborne this long, s.
    """

    gear_height_m: float = 0.08
    friction_quad: float = 0.6
    friction_payload: float = 0.5
    tension_eps_n: float = 1e-9
    landed_enter_s: float = 0.2
    landed_exit_s: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "gear_height_m",
            "friction_quad",
            "friction_payload",
            "tension_eps_n",
            "landed_enter_s",
            "landed_exit_s",
        ):
            check_positive(
                f"GroundParams.{name}", getattr(self, name), ContactError, allow_zero=True
            )
        if self.gear_height_m <= 0:
            raise ContactError(
                "GroundParams.gear_height_m must be > 0 (the quad's centre "
                "sits above its landing gear)"
            )


def cable_jerk(
    quad_mass_kg: float,
    payload_mass_kg: float,
    quad_position_m: np.ndarray,
    quad_velocity_m_s: np.ndarray,
    payload_position_m: np.ndarray,
    payload_velocity_m_s: np.ndarray,
    quad_on_ground: bool = False,
    payload_on_ground: bool = False,
    quad_hold_ns: float = 0.0,
    payload_hold_ns: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Inelastic jerk of a cable that has just reached its length.

    The impulse J acts along the cable n = (xi_Q - xi_P) / |xi_Q - xi_P| and brings the
    relative velocity along n to zero if the bodies were separating (otherwise nothing
    happens). With both bodies free the total linear momentum is conserved and the kinetic
    energy lost is mu c^2 / 2, mu = mQ mP / (mQ + mP), c the separating speed.

    A body resting on the ground (``quad_on_ground``, ``payload_on_ground``) moves only
    horizontally if the cable presses it into the ground (the ground takes the vertical part
    of its impulse), or if the cable pulls it up by no more than its hold impulse
    (``*_hold_ns``: the net downward force on it times the physics step, what gravity takes
    back within the step, so that a body dragged at a shallow angle slides instead of
    hopping every step). Otherwise it is lifted off. The energy lost is c^2 / (2 w), w the
    inverse mass along n of the bodies as constrained, never negative. Friction during the
    jerk is neglected.

    Returns
    -------
    (quad velocity, payload velocity, impulse N s) after the jerk.
    """
    d = np.asarray(quad_position_m, float) - np.asarray(payload_position_m, float)
    dist = float(np.linalg.norm(d))
    vq = np.array(quad_velocity_m_s, float)
    vp = np.array(payload_velocity_m_s, float)
    if dist == 0.0:
        return vq, vp, 0.0
    n = d / dist
    c = float(n @ (vq - vp))
    if c <= 0.0:
        return vq, vp, 0.0
    n_h = np.array([n[0], n[1], 0.0])
    # The impulse moves the quad along -n and the payload along +n; -n_z and +n_z are the
    # vertical pulls on each per unit impulse.
    blocked_q, blocked_p = quad_on_ground, payload_on_ground
    for _ in range(3):
        dq = n_h if blocked_q else n
        dp = n_h if blocked_p else n
        w = float(n @ dq) / quad_mass_kg + float(n @ dp) / payload_mass_kg
        if w <= 0.0:
            return vq, vp, 0.0
        impulse = c / w
        lift_q = blocked_q and impulse * -n[2] > quad_hold_ns
        lift_p = blocked_p and impulse * n[2] > payload_hold_ns
        if not (lift_q or lift_p):
            break
        blocked_q, blocked_p = blocked_q and not lift_q, blocked_p and not lift_p
    return vq - (impulse / quad_mass_kg) * dq, vp + (impulse / payload_mass_kg) * dp, impulse


def ground_impact(velocity_m_s: np.ndarray, friction: float) -> np.ndarray:
    """Plastic impact on the ground: vertical velocity to zero, Coulomb friction impulse.

    The normal impulse per unit mass is -vz (if the body moves down); the tangential one is
    at most ``friction`` times that, opposite the horizontal velocity, and stops it if it can.
    """
    v = np.array(velocity_m_s, float)
    jn = max(-v[2], 0.0)
    v[2] = max(v[2], 0.0)
    speed = math.hypot(v[0], v[1])
    if speed > 0.0:
        scale = max(0.0, 1.0 - friction * jn / speed)
        v[0] *= scale
        v[1] *= scale
    return v
