"""The vehicle's physics seam: the hybrid slack/taut cable and ground model behind one class."""

from __future__ import annotations

import numpy as np

from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.hybrid import HybridIntegrator
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant, accelerations, hover
from quadpayload.sim.plant.state import (
    BODY_EULER_ANGLES,
    BODY_EULER_RATES,
    BODY_PAYLOAD_POSITION,
    BODY_QUAD_POSITION,
    BODY_QUAD_VELOCITY,
    PSI,
)
from quadpayload.sim.vehicle.flight_controller import Contact, Spawn


class Physics:
    """The seam around the integrator: the hybrid slack/taut cable + ground model.

    :class:`quadpayload.sim.plant.hybrid.HybridIntegrator` with the ground at z = 0. A hover spawn
    starts taut, so until an event occurs it is bitwise the taut-only
    :class:`quadpayload.sim.plant.integrate.Integrator`; a landed spawn starts with both bodies at
    rest on the ground and the cable slack.
    """

    def __init__(self, plant: Plant, spawn: Spawn, dt_s: float, motor_lag_s: float = 0.0) -> None:
        if spawn.kind == "hover":
            x0 = hover(plant, spawn.payload_position_nwu_m).x0.copy()
            x0[PSI] = spawn.yaw_rad
            self.integrator = HybridIntegrator(
                plant, x0, dt_s=dt_s, omega=hover(plant).u0, motor_lag_s=motor_lag_s
            )
        else:
            self.integrator = HybridIntegrator.on_ground(
                plant,
                quad_xy_m=spawn.quad_xy_m,
                payload_offset_m=spawn.payload_offset_m,
                yaw_rad=spawn.yaw_rad,
                dt_s=dt_s,
                motor_lag_s=motor_lag_s,
            )
        self.dt_s = dt_s

    @property
    def plant(self) -> Plant:
        return self.integrator.plant

    @property
    def t_s(self) -> float:
        return self.integrator.t_s

    @property
    def x(self) -> np.ndarray:
        """Paper state (exact while taut; best effort while slack, see sim.plant.hybrid)."""
        return self.integrator.x

    @property
    def omega(self) -> np.ndarray:
        return self.integrator.omega

    @property
    def landed(self) -> bool:
        """The quad's landed detector (quadpayload.sim.plant.hybrid)."""
        return self.integrator.landed

    @property
    def cable_distance_m(self) -> float:
        return self.integrator.cable_distance_m

    def contact(self) -> Contact:
        it = self.integrator
        b = it._body_array()
        return Contact(
            quad_position_m=b[BODY_QUAD_POSITION].copy(),
            quad_velocity_m_s=b[BODY_QUAD_VELOCITY].copy(),
            euler_rad=b[BODY_EULER_ANGLES].copy(),
            euler_rate_rad_s=b[BODY_EULER_RATES].copy(),
            payload_position_m=b[BODY_PAYLOAD_POSITION].copy(),
            cable_taut=it.cable_taut,
            payload_on_ground=it.payload_on_ground,
        )

    def set_plant(self, plant: Plant) -> None:
        """A physics parameter changed: same state, new masses/geometry from now on."""
        self.integrator.set_plant(plant)

    def set_motor_lag(self, tau_s: float) -> None:
        """First-order rotor-speed time constant from now on, s (0: rotors follow at once)."""
        self.integrator.motor_lag_s = float(tau_s)

    def set_payload_force(self, force_nwu_n: np.ndarray) -> None:
        """External force on the payload (wind drag) from the next step on, N, world NWU."""
        self.integrator.ext_force_n[:] = force_nwu_n

    def set_quad_drag(self, coefficient_n_s_m: float, air_nwu_m_s) -> None:
        """The quad's linear drag coefficient, N/(m/s), and the air's velocity, m/s, world NWU,
        from the next step on (the drag itself is evaluated inside the integrator)."""
        it = self.integrator
        it.quad_drag_n_s_m = float(coefficient_n_s_m)
        it.air_nwu_m_s[:] = air_nwu_m_s

    def step(self, omega_cmd: np.ndarray, n_steps: int = 1) -> None:
        self.integrator.step(omega_cmd, n_steps)

    def accelerations(self) -> np.ndarray:
        """Generalized accelerations of the paper state (taut model). On the ground zero;
        while slack in the air, the taut formula at the best-effort state (approximate)."""
        it = self.integrator
        if it.quad_on_ground:
            return np.zeros(8)
        # The step's cached stage holds the speeds of the next tick: with a rotor lag it almost
        # never matches the current ones, so the lookup is skipped (it gives bitwise the
        # kernel's value when it does match).
        if it.motor_lag_s == 0.0:
            qdd = it.cached_accelerations()
            if qdd is not None:
                return qdd
        plant = it.plant
        status, qdd = kernels.checked_accelerations(
            it.x, it.omega, it._forces(), plant.mixer, plant.params
        )
        return qdd if status == kernels.OK else np.zeros(8)


def warm_up_kernels(plant: Plant, x0: np.ndarray, dt_s: float, period_ticks: int) -> None:
    """Load the compiled kernels now (compiling them on a fresh install), not on the first
    real-time tick.

    Each kernel is loaded per argument types, so the scratch physics goes through the
    very calls the vehicle's loop makes (a hover and a ground spawn, one tick and a period of
    ``period_ticks``, q'' from the step cache and from the model) rather than similar ones.
    """
    u0 = hover(plant).u0
    Integrator(plant, x0.copy(), dt_s=dt_s).step(u0, 1)
    for spawn in (Spawn(kind="hover"), Spawn(kind="landed", payload_offset_m=(0.1, 0.0))):
        physics = Physics(plant, spawn, dt_s)
        physics.step(u0, 1)
        physics.step(u0 * 1.2, period_ticks)
        physics.accelerations()
        physics.contact()
    # the ground spawn on through lift-off (slack flight) and the payload's pickup (taut again,
    # about 0.4 s in): its kernels load here, not in the first real-time pickup
    physics.step(u0 * 1.2, 1000)
    accelerations(plant, x0, u0)
    accelerations(plant, x0, u0, np.zeros(3))
