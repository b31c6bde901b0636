"""Quad-only climb/descent law for the phases where the payload does not hang on the cable.

While the cable is slack or the payload rests on the ground the LQR hold controller
(:mod:`quadpayload.sim.vehicle.hold`), designed for the taut hanging configuration, does not apply.
This law treats the quad as a lone rigid body: a velocity loop with integral action on the vertical
(collective thrust), a PD loop on the horizontal position (through small tilt angles), and a PD
attitude loop; the wrench is turned into rotor speeds through the airframe's mixer.

Frames: world NWU (z up), body FLU, Z-Y-X Euler angles (paper frame), SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.sim.plant.model import Plant

#: Largest tilt the horizontal loop asks for, rad.
MAX_TILT_RAD = 0.25
#: Largest horizontal acceleration the horizontal loop asks for, m/s^2.
MAX_HORIZONTAL_ACCEL_M_S2 = 2.0


@dataclass(frozen=True)
class QuadOnlyGains:
    """Loop gains (per unit mass or inertia, so the same numbers fit any airframe).

    Attributes
    ----------
    kv_z, ki_z
        Vertical velocity loop, 1/s and 1/s^2.
    kp_xy, kd_xy
        Horizontal position loop, 1/s^2 and 1/s.
    kp_att, kd_att
        Attitude loop, 1/s^2 and 1/s (about 8 rad/s, well damped).
    """

    kv_z: float = 3.0
    ki_z: float = 2.0
    kp_xy: float = 1.0
    kd_xy: float = 1.8
    kp_att: float = 64.0
    kd_att: float = 14.0


class QuadOnlyController:
    """Climb or descend at a set vertical speed while holding a horizontal position, level
    attitude and a heading.

    Parameters
    ----------
    plant
        The plant (quad mass, inertia, mixer, rotor limit).
    target_xy_m
        Quad position to hold, world x, y, m.
    yaw_rad
        Heading to hold (psi), rad.
    gains
        Loop gains.
    """

    def __init__(
        self,
        plant: Plant,
        target_xy_m: tuple[float, float],
        yaw_rad: float,
        gains: QuadOnlyGains = QuadOnlyGains(),  # noqa: B008 (frozen)
    ) -> None:
        af = plant.airframe
        self.plant = plant
        self.gains = gains
        self.target_xy = np.array(target_xy_m, dtype=float)
        self.yaw_rad = float(yaw_rad)
        self.vz_ref_m_s = 0.0
        self.integral_m_s2 = 0.0
        self._mQ = af.quad_mass_kg
        self._g = af.gravity_m_s2
        self._J = np.array(af.inertia_kg_m2, dtype=float)
        # Rows Fz, Mx, My, Mz of the body wrench per omega^2 (square for a quad).
        self._alloc = np.array(plant.mixer[2:6], dtype=float)
        self._omax = float(plant.omega_max_rad_s)

    def command(
        self,
        quad_position_m: np.ndarray,
        quad_velocity_m_s: np.ndarray,
        euler_rad: np.ndarray,
        euler_rate_rad_s: np.ndarray,
        carried_mass_kg: float,
        dt_s: float,
    ) -> np.ndarray:
        """Rotor speeds (rad/s, model order, within [0, omega_max]).

        ``carried_mass_kg`` is the mass the thrust must hold up besides the quad (the
        payload's while it hangs, else 0): feed-forward for the collective.
        """
        gn = self.gains
        phi, theta, psi = (float(v) for v in euler_rad)
        ev = self.vz_ref_m_s - float(quad_velocity_m_s[2])
        az = gn.kv_z * ev + self.integral_m_s2
        m = self._mQ + carried_mass_kg
        tilt = max(math.cos(phi) * math.cos(theta), 0.5)
        fz = m * (self._g + az) / tilt
        # Horizontal: acceleration wanted in the world, seen in the heading frame, as tilt.
        e = self.target_xy - np.asarray(quad_position_m[:2], float)
        a = gn.kp_xy * e - gn.kd_xy * np.asarray(quad_velocity_m_s[:2], float)
        norm = float(np.hypot(a[0], a[1]))
        if norm > MAX_HORIZONTAL_ACCEL_M_S2:
            a *= MAX_HORIZONTAL_ACCEL_M_S2 / norm
        c, s = math.cos(psi), math.sin(psi)
        a_fwd, a_left = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        theta_ref = max(-MAX_TILT_RAD, min(MAX_TILT_RAD, a_fwd / self._g))
        phi_ref = max(-MAX_TILT_RAD, min(MAX_TILT_RAD, -a_left / self._g))
        e_att = np.array(
            [phi_ref - phi, theta_ref - theta, math.remainder(self.yaw_rad - psi, 2 * math.pi)]
        )
        moments = self._J * (gn.kp_att * e_att - gn.kd_att * np.asarray(euler_rate_rad_s, float))
        w2 = np.linalg.solve(self._alloc, np.concatenate([[fz], moments]))
        omega = np.sqrt(np.clip(w2, 0.0, self._omax**2))
        if 0.0 < w2.min() and w2.max() < self._omax**2:
            # Anti-windup: integrate only while no rotor saturates; bounded to +-g/2.
            self.integral_m_s2 += gn.ki_z * ev * dt_s
            self.integral_m_s2 = max(-0.5 * self._g, min(0.5 * self._g, self.integral_m_s2))
        return omega
