"""In-process closed loop: the plant (:class:`quadpayload.sim.plant.integrate.Integrator`) and the
tracking law.

The physics runs with fixed RK4 steps at ``physics_rate_hz``; the law runs at
``control_rate_hz`` and its command is held (zero-order hold) for the physics steps between
two updates. The plant saturates rotor speeds to [0, omega_max] and may lag them
(first-order); optional seeded input noise w (the paper's u_n, added to the command and held
with it) and a constant wind force on the payload act as disturbances. Everything is
deterministic for a given seed. It lives in ``bridge/`` because ``sim/`` never imports
``bridge/``.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quadpayload.bridge.control.law import TrackingLaw
from quadpayload.bridge.control.reference import Reference, ReferenceSample, tabulate
from quadpayload.firmware_params import ModelError, QuadPayloadError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.state import N_INPUTS, N_STATES, N_TRACKING, PAYLOAD_POSITION

log = logging.getLogger(__name__)


class SimConfigError(QuadPayloadError, ValueError):
    """A closed-loop simulation setting is out of range."""


@dataclass(frozen=True)
class SimConfig:
    """Settings of one closed-loop run.

    Attributes
    ----------
    duration_s
        Simulated time, s.
    physics_rate_hz
        RK4 step rate, Hz (must be an integer multiple of ``control_rate_hz``).
    control_rate_hz
        Law update rate, Hz.
    motor_lag_s
        First-order motor time constant, s (0: ideal motors).
    noise_std_rad_s
        Standard deviation of the input noise w added to each rotor command, rad/s
        (drawn once per control period, held with the command).
    seed
        Seed of the noise generator.
    wind_force_n
        Constant world-frame force on the payload, N (paper frame).
    loop_delay_s
        Delay from the state sample to the rotors, s (rounded to physics steps): each
        command reaches the plant this much after the state it was computed from.
    rotor_telemetry
        Hand the law the plant's rotor speeds before each update (ESC telemetry), when the
        law takes them (``set_rotor_speeds``).
    """

    duration_s: float = 20.0
    physics_rate_hz: float = 1000.0
    control_rate_hz: float = 250.0
    motor_lag_s: float = 0.0
    noise_std_rad_s: float = 0.0
    seed: int = 0
    wind_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    loop_delay_s: float = 0.0
    rotor_telemetry: bool = False

    def __post_init__(self) -> None:
        for name in ("duration_s", "physics_rate_hz", "control_rate_hz"):
            check_positive(name, getattr(self, name), SimConfigError)
        for name in ("motor_lag_s", "noise_std_rad_s", "loop_delay_s"):
            check_positive(name, getattr(self, name), SimConfigError, allow_zero=True)
        ratio = self.physics_rate_hz / self.control_rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise SimConfigError(
                f"physics_rate_hz ({self.physics_rate_hz:g}) must be an integer multiple of "
                f"control_rate_hz ({self.control_rate_hz:g})"
            )
        wind = np.asarray(self.wind_force_n, dtype=float)
        if wind.shape != (3,) or not np.all(np.isfinite(wind)):
            raise SimConfigError(f"wind_force_n must be three finite numbers (N), got {wind}")

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.physics_rate_hz / self.control_rate_hz))

    @property
    def n_updates(self) -> int:
        """Control updates in the run (the last one at ``duration_s``)."""
        return int(math.floor(self.duration_s * self.control_rate_hz + 1e-9)) + 1


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run sampled at every control update (n samples).

    Attributes
    ----------
    t_s
        Times, s (n,).
    x
        Plant states at those times (n, 16, paper order).
    x_d
        Desired states (n, 16).
    u_d
        Feed-forward rotor speeds (n, 4, rad/s).
    omega_cmd
        The law's commands after its saturation (n, 4, rad/s).
    omega_applied
        Command plus input noise, clipped as the plant clips it (n, 4, rad/s).
    du
        K ebar of each update (n, 4, rad/s).
    ebar
        Extended error of each update (n, 19).
    saturated
        Rotors the law clipped (n, 4, bool).
    """

    t_s: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    u_d: np.ndarray
    omega_cmd: np.ndarray
    omega_applied: np.ndarray
    du: np.ndarray
    ebar: np.ndarray
    saturated: np.ndarray

    @property
    def position_m(self) -> np.ndarray:
        """Payload position (n, 3)."""
        return self.x[:, PAYLOAD_POSITION]

    @property
    def desired_position_m(self) -> np.ndarray:
        return self.x_d[:, PAYLOAD_POSITION]


def simulate(
    plant: Plant,
    law: TrackingLaw,
    reference: Reference,
    config: SimConfig,
    x0: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> Trajectory:
    """Run the closed loop and return the trajectory at the control rate.

    Parameters
    ----------
    plant
        The plant.
    law
        The law (it is reset first; an un-engaged law starts with a zero integral).
    reference
        The reference; tabulated once at the control instants.
    config
        Rates, duration and disturbances.
    x0
        Initial state (16); defaults to the reference's ``initial_state`` if it has one,
        else to x_d(0).
    progress
        Called with the completed fraction (0..1) about ten times during the run.

    Raises
    ------
    ModelError
        If the plant reaches a singular or non-finite state (with the time it happened).
    """
    n = config.n_updates
    dt_c = 1.0 / config.control_rate_hz
    t = np.arange(n) * dt_c
    x_d_tab, u_d_tab = tabulate(reference, t)
    if x0 is None:
        x0 = getattr(reference, "initial_state", x_d_tab[0])
    integ = Integrator(
        plant,
        np.asarray(x0, dtype=float),
        dt_s=1.0 / config.physics_rate_hz,
        motor_lag_s=config.motor_lag_s,
        omega=u_d_tab[0].copy(),
    )
    integ.ext_force_n = np.asarray(config.wind_force_n, dtype=float).copy()
    rng = np.random.default_rng(config.seed)
    omega_max = plant.omega_max_rad_s

    x = np.empty((n, N_STATES))
    cmd = np.empty((n, N_INPUTS))
    applied = np.empty((n, N_INPUTS))
    du = np.empty((n, N_INPUTS))
    ebar = np.empty((n, N_TRACKING))
    sat = np.empty((n, N_INPUTS), dtype=bool)
    law.reset()
    # A loop delay of q control periods and r physics steps: in period k the rotors get the
    # command of update k - q - 1 for the first r steps and that of update k - q for the
    # rest (before the first update: the hover speeds). Only with a delay, so the paper's
    # runs take exactly the path they always took.
    delay_steps = int(round(config.loop_delay_s * config.physics_rate_hz))
    q, r = divmod(delay_steps, config.substeps)
    sent = deque([u_d_tab[0].copy()] * (q + 1), maxlen=q + 2)
    telemetry = config.rotor_telemetry and hasattr(law, "set_rotor_speeds")
    report_every = max(1, n // 10)
    for k in range(n):
        x[k] = integ.x
        ref = ReferenceSample(x_d_tab[k], u_d_tab[k])
        if telemetry:
            law.set_rotor_speeds(integ.omega.copy(), float(t[k]))
        cmd[k] = law.update(float(t[k]), x[k], ref)
        du[k] = law.last_du
        ebar[k] = law.last_ebar
        sat[k] = law.saturated
        u = cmd[k]
        if config.noise_std_rad_s > 0:
            u = u + rng.normal(0.0, config.noise_std_rad_s, N_INPUTS)
        applied[k] = np.clip(u, 0.0, omega_max)
        if k == n - 1:
            break
        try:
            if delay_steps:
                sent.append(applied[k])
                if r:
                    integ.step(sent[0], r)
                integ.step(sent[1], config.substeps - r)
            else:
                integ.step(applied[k], config.substeps)
        except ModelError as exc:
            raise ModelError(f"at t = {t[k]:.3f} s: {exc}") from exc
        if progress is not None and (k + 1) % report_every == 0:
            progress((k + 1) / n)
    if progress is not None:
        progress(1.0)
    return Trajectory(t, x, x_d_tab, u_d_tab, cmd, applied, du, ebar, sat)
