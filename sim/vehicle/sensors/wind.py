"""The air the vehicle flies in: mean wind plus Dryden turbulence, and its drag on the payload.

The turbulence is :class:`quadpayload.sim.plant.turbulence.DrydenTurbulence`; the force goes
into the integrator's external payload force (``ext_force_n``, world NWU), the existing path
of the plant kernels. The quad's own drag is not applied: the kernels take an external force
on the payload only (docs/vehicle.md, known limitations).
"""

from __future__ import annotations

import math

import numpy as np

from quadpayload.sim.plant.turbulence import DrydenTurbulence, drag_force_n, gust_to_world
from quadpayload.sim.vehicle.sensors.realism import Realism


class Wind:
    """Mean wind + gusts at the vehicle, and the payload's drag.

    Parameters
    ----------
    realism
        ``SIM_WIND_*`` and ``SIM_DRAG_PAY``.
    rng
        The wind's generator.
    """

    def __init__(self, realism: Realism, rng: np.random.Generator, altitude_m: float = 0.0) -> None:
        r = realism
        # NED mean wind -> NWU.
        self.mean_nwu_m_s = np.array([r.wind_north_m_s, -r.wind_east_m_s, 0.0])
        self.payload_drag_m2 = r.payload_drag_m2
        speed = math.hypot(r.wind_north_m_s, r.wind_east_m_s)
        self.turbulence = DrydenTurbulence(r.wind_w20_m_s, speed, rng, altitude_m)
        self.air_nwu_m_s = self.mean_nwu_m_s.copy()

    def payload_force_n(
        self, dt_s: float, payload_position_nwu_m: np.ndarray, payload_velocity_nwu_m_s: np.ndarray
    ) -> np.ndarray:
        """Advance the gusts ``dt_s`` and return the drag on the payload (world NWU), N."""
        if self.turbulence.w20_m_s > 0.0 and dt_s > 0.0:
            self.turbulence.set_altitude(float(payload_position_nwu_m[2]))
            gust = gust_to_world(self.turbulence.step(dt_s), self.mean_nwu_m_s)
            self.air_nwu_m_s = self.mean_nwu_m_s + gust
        rel = self.air_nwu_m_s - np.asarray(payload_velocity_nwu_m_s, dtype=float)
        if not np.all(np.isfinite(rel)):
            return np.zeros(3)
        return drag_force_n(self.payload_drag_m2, rel)


def is_calm(realism: Realism) -> bool:
    """No drag (so no wind force at all): nothing to compute."""
    return realism.payload_drag_m2 == 0.0
