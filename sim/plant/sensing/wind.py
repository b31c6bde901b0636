"""The air the vehicle flies in: mean wind plus Dryden turbulence, and its drag on the payload.

The turbulence is :class:`quadpayload.sim.plant.turbulence.DrydenTurbulence`; the force goes
into the integrator's external payload force (``ext_force_n``, world NWU), the existing path
of the plant kernels. The quad's own drag against this air (``SIM_DRAG_QUAD``,
:mod:`quadpayload.sim.plant.drag`) is the integrator's, from :attr:`Wind.air_nwu_m_s`. The vehicle
(:mod:`quadpayload.sim.vehicle.sensing`) and the bridge's closed loop
(:mod:`quadpayload.bridge.analysis.closed_loop`) both compose their wind with :class:`Wind`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from quadpayload.sim.plant.sensing.realism import Realism
from quadpayload.sim.plant.turbulence import DrydenTurbulence, drag_force_n, gust_to_world


class Wind:
    """Mean wind + gusts at the vehicle, and the payload's drag.

    Parameters
    ----------
    mean_nwu_m_s
        Mean wind, the air's velocity, world NWU, m/s (horizontal: its speed sets the
        turbulence's scales).
    w20_m_s
        MIL-F-8785C turbulence: wind speed at 20 ft, m/s (0: no gusts).
    payload_drag_m2
        Payload drag area C_d A, m^2.
    rng
        The gusts' generator.
    altitude_m
        Initial altitude of the turbulence's scales, m.
    """

    def __init__(
        self,
        mean_nwu_m_s: Sequence[float],
        w20_m_s: float,
        payload_drag_m2: float,
        rng: np.random.Generator,
        altitude_m: float = 0.0,
    ) -> None:
        self.mean_nwu_m_s = np.array(mean_nwu_m_s, dtype=float)
        self.payload_drag_m2 = float(payload_drag_m2)
        speed = math.hypot(self.mean_nwu_m_s[0], self.mean_nwu_m_s[1])
        self.turbulence = DrydenTurbulence(w20_m_s, speed, rng, altitude_m)
        self.air_nwu_m_s = self.mean_nwu_m_s.copy()

    @classmethod
    def from_realism(
        cls, realism: Realism, rng: np.random.Generator, altitude_m: float = 0.0
    ) -> Wind:
        """The wind of ``SIM_WIND_*`` and ``SIM_DRAG_PAY`` (the mean given NED)."""
        r = realism
        mean = (r.wind_north_m_s, -r.wind_east_m_s, 0.0)  # NED -> NWU
        return cls(mean, r.wind_w20_m_s, r.payload_drag_m2, rng, altitude_m)

    def payload_force_n(
        self,
        dt_s: float,
        payload_position_nwu_m: Sequence[float],
        payload_velocity_nwu_m_s: Sequence[float],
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
