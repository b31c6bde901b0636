"""In-process closed loop: the plant (:class:`quadpayload.sim.plant.integrate.Integrator`, or
:class:`quadpayload.sim.plant.hybrid.HybridIntegrator`) and the tracking law.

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
from typing import Any

import numpy as np

from quadpayload.bridge.control.law import TrackingLaw
from quadpayload.bridge.control.reference import Reference, ReferenceSample, tabulate
from quadpayload.firmware_params import ModelError, QuadPayloadError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.hybrid import HybridIntegrator
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.sensing.wind import Wind
from quadpayload.sim.plant.state import (
    N_INPUTS,
    N_STATES,
    N_TRACKING,
    PAYLOAD_POSITION,
    PAYLOAD_VELOCITY,
    PHI,
    THETA,
)

log = logging.getLogger(__name__)

#: Updates between two checks of an observer's health (10: 25 Hz at a 250 Hz law).
HEALTH_EVERY = 10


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
        command reaches the plant this much after the state it was computed from; before the
        first command arrives the rotors hold their initial speeds.
    rotor_telemetry
        Hand the law the plant's rotor speeds before each update (ESC telemetry), when the
        law takes them (``set_rotor_speeds``).
    hybrid_cable
        Fly the hybrid plant (:class:`quadpayload.sim.plant.hybrid.HybridIntegrator`, no
        ground): the cable may go slack and taut again. While it stays taut the trajectory
        is bitwise that of the taut-only model (False, the paper's hypothesis).
    wind_mean_m_s
        Mean wind, the air's velocity, world NWU, m/s (the vehicle's ``SIM_WIND_N/E``).
    wind_w20_m_s
        MIL-F-8785C turbulence: wind speed at 20 ft, m/s (``SIM_WIND_W20``; 0: no gusts).
    payload_drag_m2
        Payload drag area C_d A, m^2 (``SIM_DRAG_PAY``): the wind acts through the drag on
        the payload, as on the vehicle (:mod:`quadpayload.sim.plant.turbulence`), updated
        once per control period from the payload's velocity; 0: no wind force.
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
    hybrid_cable: bool = False
    wind_mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_w20_m_s: float = 0.0
    payload_drag_m2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("duration_s", "physics_rate_hz", "control_rate_hz"):
            check_positive(name, getattr(self, name), SimConfigError)
        for name in ("motor_lag_s", "noise_std_rad_s", "loop_delay_s", "wind_w20_m_s",
                     "payload_drag_m2"):  # fmt: skip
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
        mean = np.asarray(self.wind_mean_m_s, dtype=float)
        if mean.shape != (3,) or not np.all(np.isfinite(mean)):
            raise SimConfigError(f"wind_mean_m_s must be three finite numbers (m/s), got {mean}")

    @property
    def windy(self) -> bool:
        """Whether the payload feels a wind force that changes with its motion."""
        return self.payload_drag_m2 > 0.0

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.physics_rate_hz / self.control_rate_hz))

    @property
    def delay_steps(self) -> int:
        """The loop delay in whole physics steps."""
        return int(round(self.loop_delay_s * self.physics_rate_hz))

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
        Command plus input noise, clipped as the plant clips it (n, 4, rad/s): what each
        update sends; with a loop delay it reaches the rotors that much later.
    du
        K ebar of each update (n, 4, rad/s).
    ebar
        Extended error of each update (n, 19).
    saturated
        Rotors the law clipped (n, 4, bool).
    events
        Cable and contact events of the hybrid plant
        (:class:`quadpayload.sim.plant.hybrid.Event`), in order; empty for the taut-only plant.
    stopped
        Why the ``stop`` callback ended the run early ("" when it ran to the end).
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
    events: tuple = ()
    stopped: str = ""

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
    stop: Callable[[float, np.ndarray, np.ndarray], str | None] | None = None,
    observer: Any = None,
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
    stop
        Called at every update with (t_s, x, x_d) after the law's update; a returned string
        ends the run there (e.g. a safety envelope, as the bridge's flight ends at one): the
        trajectory then stops at that sample and :attr:`Trajectory.stopped` says why.
    observer
        What the law reads instead of the true state (e.g.
        :class:`quadpayload.bridge.analysis.sensed_loop.SensedState`): at every update
        ``observer.state(t_s, integrator)`` returns the state the law gets (None: none yet,
        the rotors hold the hover speeds), ``observer.commanded(t_s, omega)`` takes each
        command and returns what reaches the rotors (the loop delay later: a delay the
        observer is not told of), and ``observer.health()``
        (every :data:`HEALTH_EVERY` updates) a reason to end the run ("estimator"), as a
        flight hands back. The trajectory holds the true states.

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
    x0 = np.asarray(x0, dtype=float)
    dt_p = 1.0 / config.physics_rate_hz
    if config.hybrid_cable:
        integ = HybridIntegrator(
            plant,
            x0,
            dt_s=dt_p,
            motor_lag_s=config.motor_lag_s,
            omega=u_d_tab[0].copy(),
            ground=None,
        )
    else:
        integ = Integrator(
            plant, x0, dt_s=dt_p, motor_lag_s=config.motor_lag_s, omega=u_d_tab[0].copy()
        )
    integ.ext_force_n = np.asarray(config.wind_force_n, dtype=float).copy()
    rng = np.random.default_rng(config.seed)
    air = _PayloadWind(config) if config.windy else None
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
    delay_steps = config.delay_steps
    q, r = divmod(delay_steps, config.substeps)
    sent = deque([u_d_tab[0].copy()] * (q + 1), maxlen=q + 2)
    telemetry = config.rotor_telemetry and hasattr(law, "set_rotor_speeds")
    report_every = max(1, n // 10)
    stopped = ""
    hold = u_d_tab[0].copy()
    for k in range(n):
        x[k] = integ.x
        ref = ReferenceSample(x_d_tab[k], u_d_tab[k])
        x_law = x[k]
        if observer is not None:
            x_law = observer.state(float(t[k]), integ)
        if x_law is None:  # no estimate yet: the rotors hold the hover speeds
            cmd[k], du[k], ebar[k], sat[k] = hold, 0.0, 0.0, False
        else:
            if telemetry:
                law.set_rotor_speeds(integ.omega.copy(), float(t[k]))
            cmd[k] = law.update(float(t[k]), x_law, ref)
            du[k] = law.last_du
            ebar[k] = law.last_ebar
            sat[k] = law.saturated
        u = cmd[k]
        if config.noise_std_rad_s > 0:
            u = u + rng.normal(0.0, config.noise_std_rad_s, N_INPUTS)
        # np.minimum(np.maximum(...)) is np.clip's arithmetic at a third of its call overhead
        # (this runs at every update of every campaign run).
        u = np.minimum(np.maximum(u, 0.0), omega_max)
        if observer is not None:
            u = observer.commanded(float(t[k]), u)
        applied[k] = u
        if k == n - 1:
            break
        if stop is not None:
            reason = stop(float(t[k]), x[k], x_d_tab[k])
            if reason:
                stopped, n = str(reason), k + 1
                break
        if observer is not None and k % HEALTH_EVERY == 0 and observer.health() is not None:
            stopped, n = "estimator", k + 1
            break
        if air is not None:
            integ.ext_force_n = air.force_n(1.0 / config.control_rate_hz, x[k])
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
    events = tuple(integ.events) if config.hybrid_cable else ()
    if stopped:
        t, x, x_d_tab, u_d_tab = t[:n], x[:n], x_d_tab[:n], u_d_tab[:n]
        cmd, applied, du, ebar, sat = cmd[:n], applied[:n], du[:n], ebar[:n], sat[:n]
    return Trajectory(t, x, x_d_tab, u_d_tab, cmd, applied, du, ebar, sat, events, stopped)


class _PayloadWind:
    """The run's wind held for a control period: the vehicle's composition
    (:class:`quadpayload.sim.plant.sensing.wind.Wind`: mean wind plus Dryden gusts, the
    payload's quadratic drag), with the gusts on their own generator seeded from the run's
    seed (so the input noise draws do not change), plus the constant ``wind_force_n``.
    """

    def __init__(self, config: SimConfig) -> None:
        self.extra = np.asarray(config.wind_force_n, dtype=float)
        rng = np.random.default_rng([int(config.seed), 1])
        self.wind = Wind(config.wind_mean_m_s, config.wind_w20_m_s, config.payload_drag_m2, rng)

    def force_n(self, dt_s: float, x: np.ndarray) -> np.ndarray:
        """Advance the gusts ``dt_s`` and return the force on the payload at state x, N."""
        f = self.wind.payload_force_n(dt_s, x[list(PAYLOAD_POSITION)], x[list(PAYLOAD_VELOCITY)])
        return self.extra + f


@dataclass(frozen=True)
class Envelope:
    """A safety envelope as a ``stop`` condition: the first sample where the quad tilts beyond
    ``max_tilt_rad`` ("tilt") or the payload is farther than ``max_error_m`` from the
    reference ("error") ends the run, as the bridge's flight hands back there."""

    max_tilt_rad: float
    max_error_m: float

    def __call__(self, t_s: float, x: np.ndarray, x_d: np.ndarray) -> str | None:
        # cos(tilt) = cos(phi) cos(theta) for Z-Y-X angles: the angle of body z from vertical.
        if math.cos(x[PHI]) * math.cos(x[THETA]) < math.cos(self.max_tilt_rad):
            return "tilt"
        e2 = sum((x[i] - x_d[i]) ** 2 for i in PAYLOAD_POSITION)
        if e2 > self.max_error_m**2:
            return "error"
        return None


#: Below this fraction of the hanging payload's weight the compiled loop hands a run to the
#: Python path, whose hybrid plant decides whether the cable goes slack (a margin, so the
#: two paths never disagree about an event at rounding level or through the motor lag).
SLACK_MARGIN = 0.1


def simulate_compiled(
    plant: Plant,
    law: Any,
    reference: Reference,
    config: SimConfig,
    x0: np.ndarray | None = None,
    envelope: Envelope | None = None,
) -> Trajectory:
    """:func:`simulate` (with ``stop=envelope``) as one compiled loop: the same trajectory,
    bitwise, at about a third of the cost (:mod:`.closed_loop_kernel`).

    Runs whose cable tension comes within :data:`SLACK_MARGIN` of zero (with
    ``hybrid_cable``), or whose plant or law breaks down, are flown again by :func:`simulate`,
    so slack phases, events and errors are exactly its; so is a law other than a plain
    :class:`TrackingLaw` or an :class:`~quadpayload.bridge.control.augmented_law.AugmentedLaw`
    on its own rotor observer (e.g. one behind a prefilter) and a windy run (its force
    follows the payload's motion). The law object is only read (its gain
    and limits); it is left reset, not advanced.
    """
    from quadpayload.bridge.analysis import closed_loop_kernel as ck
    from quadpayload.bridge.control.augmented_law import AugmentedLaw

    augmented = type(law) is AugmentedLaw
    if (not (augmented or type(law) is TrackingLaw) or config.windy
            or (augmented and config.rotor_telemetry)):  # fmt: skip
        return simulate(plant, law, reference, config, x0=x0, stop=envelope)

    n = config.n_updates
    t = np.arange(n) * (1.0 / config.control_rate_hz)
    x_d_tab, u_d_tab = tabulate(reference, t)
    if x0 is None:
        x0 = getattr(reference, "initial_state", x_d_tab[0])
    x = np.array(x0, dtype=float)
    if x.shape != (N_STATES,) or not np.all(np.isfinite(x)):
        raise ModelError(f"initial state must be 16 finite values, got shape {x.shape}")
    omega = np.array(u_d_tab[0], dtype=float)
    use_noise = config.noise_std_rad_s > 0
    noise = (
        np.random.default_rng(config.seed).normal(0.0, config.noise_std_rad_s, (n, N_INPUTS))
        if use_noise
        else np.zeros((1, N_INPUTS))
    )
    ext = np.asarray(config.wind_force_n, dtype=float).copy()
    p = plant.params
    weight_n = plant.airframe.payload_mass_kg * plant.airframe.gravity_m_s2
    tension_min = SLACK_MARGIN * weight_n if config.hybrid_cable else -math.inf
    tilt = envelope.max_tilt_rad if envelope is not None else math.pi
    err = envelope.max_error_m if envelope is not None else math.inf
    out_x = np.empty((n, N_STATES))
    out_cmd = np.empty((n, N_INPUTS))
    out_applied = np.empty((n, N_INPUTS))
    out_du = np.empty((n, N_INPUTS))
    out_ebar = np.empty((n, N_TRACKING))
    out_sat = np.empty((n, N_INPUTS), dtype=np.bool_)
    law.reset()
    lc = law.config
    period = 1.0 / config.control_rate_hz
    if augmented:
        K, Kw, Kxi, phi = law.loop_arrays(period)
        law_inputs = (True, Kw, Kxi, phi, round(period, 9), law.augmentation.has_rotors)
    else:
        K, zero = law.K, np.zeros((4, 4))
        law_inputs = (False, zero, zero, zero, period, False)
    status, rows = ck.run(
        K, x, omega, x_d_tab, u_d_tab, t, noise, use_noise, plant.mixer, ext, p,
        1.0 / config.physics_rate_hz, config.substeps, config.delay_steps,
        float(config.motor_lag_s), plant.omega_max_rad_s, lc.omega_min_rad_s,
        lc.omega_max_rad_s, lc.max_dt_s, math.cos(tilt), err * err, tension_min,
        *law_inputs, out_x, out_cmd, out_applied, out_du, out_ebar, out_sat,
    )  # fmt: skip
    if status not in (ck.DONE, ck.STOP_TILT, ck.STOP_ERROR):
        return simulate(plant, law, reference, config, x0=x0, stop=envelope)
    stopped = {ck.DONE: "", ck.STOP_TILT: "tilt", ck.STOP_ERROR: "error"}[status]
    k = rows
    return Trajectory(
        t[:k], out_x[:k], x_d_tab[:k], u_d_tab[:k], out_cmd[:k], out_applied[:k],
        out_du[:k], out_ebar[:k], out_sat[:k], (), stopped,
    )  # fmt: skip
