"""Fixed-step RK4 integration of the plant with rotor saturation and optional motor lag."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadpayload.firmware_params import ModelError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.model import Plant, _raise_for
from quadpayload.sim.plant.state import N_INPUTS, N_STATES


def saturate_rotors(omega_rad_s: np.ndarray, omega_max_rad_s: float) -> np.ndarray:
    """Clip rotor speeds to [0, omega_max]; a non-finite command is an error, never clipped."""
    omega = np.asarray(omega_rad_s, dtype=float)
    if not np.all(np.isfinite(omega)):
        raise ModelError("rotor speed command contains NaN or inf")
    return np.clip(omega, 0.0, omega_max_rad_s)


@dataclass
class Integrator:
    """Advances the plant state with fixed RK4 steps; deterministic for given inputs.

    Parameters
    ----------
    plant
        The plant.
    x
        Initial state (16, paper order); copied.
    dt_s
        Physics step, s (default 1 ms, i.e. 1 kHz).
    motor_lag_s
        First-order motor time constant, s; 0 for ideal motors.
    omega
        Initial rotor speeds, rad/s (defaults to hover speeds if None).
    """

    plant: Plant
    x: np.ndarray
    dt_s: float = 1e-3
    motor_lag_s: float = 0.0
    omega: np.ndarray | None = None
    t_s: float = 0.0
    ext_force_n: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.x = np.array(self.x, dtype=float)
        if self.x.shape != (N_STATES,):
            raise ModelError(f"state must have shape (16,), got {self.x.shape}")
        check_positive("dt_s", self.dt_s, ModelError)
        if self.motor_lag_s < 0:
            raise ModelError(f"motor_lag_s must be >= 0, got {self.motor_lag_s}")
        if self.omega is None:
            from quadpayload.sim.plant.model import hover

            self.omega = hover(self.plant).u0.copy()
        self.omega = np.array(self.omega, dtype=float)
        if self.omega.shape != (N_INPUTS,):
            raise ModelError("omega must have 4 entries")
        self.ext_force_n = np.array(self.ext_force_n, dtype=float)

    def step(self, omega_cmd_rad_s: np.ndarray, n_steps: int = 1) -> np.ndarray:
        """Hold ``omega_cmd`` (saturated to [0, omega_max]) for ``n_steps`` physics steps.

        Returns the new state (a view of the integrator's own array; copy to keep it).

        Raises
        ------
        ModelError
            For a non-finite command (nothing is applied), or if the state becomes singular
            or non-finite.
        """
        cmd = np.asarray(omega_cmd_rad_s, dtype=float)
        if cmd.shape != (N_INPUTS,):
            raise ModelError(f"rotor command must have shape (4,), got {cmd.shape}")
        status, done = kernels.rk4_steps(
            self.x,
            cmd,
            self.omega,
            self.plant.mixer,
            self.ext_force_n,
            self.plant.params,
            self.dt_s,
            int(n_steps),
            float(self.motor_lag_s),
            self.plant.omega_max_rad_s,
        )
        self.t_s += done * self.dt_s
        _raise_for(status, self.x)
        return self.x


def simulate(
    plant: Plant,
    x0: np.ndarray,
    omega_rad_s: np.ndarray,
    duration_s: float,
    dt_s: float = 1e-3,
) -> np.ndarray:
    """Integrate with constant rotor speeds; returns the states at every step (n+1, 16)."""
    n = int(round(duration_s / dt_s))
    integ = Integrator(plant, x0, dt_s=dt_s, omega=np.asarray(omega_rad_s, dtype=float))
    out = np.empty((n + 1, N_STATES))
    out[0] = integ.x
    for k in range(n):
        out[k + 1] = integ.step(omega_rad_s)
    return out
