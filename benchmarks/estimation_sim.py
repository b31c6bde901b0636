"""A simulated truth and its sensors, for the estimator's in-process tests and benchmark.

The truth is the plant integrated at 1 kHz (:class:`Integrator`, rotor lag included) under
the vehicle's own hover controller, which steps its setpoint so the cable swings. Sensors
sample the truth on their own schedules, add seeded noise (and quantization for the encoder),
and deliver each reading after its latency: the estimator sees them in arrival order with
their sample times, as the bridge does. The oracle is the known truth at every instant.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from quadpayload.bridge.estimation import (
    ACCEL,
    ATTITUDE,
    BODY_RATES,
    CABLE,
    QUAD_POS,
    QUAD_VEL,
    Reading,
)
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant import drag
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant, accelerations, hover
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    DALPHA,
    DBETA,
    P_FLIP,
    PAYLOAD_POSITION,
    PHI,
    PSI,
    THETA,
)
from quadpayload.sim.vehicle.hold import HoldController, design_hold_gain
from quadpayload.sim.vehicle.telemetry import (
    body_rates_frd,
    cable_direction,
    cable_direction_accel,
    euler_ned,
    quad_position_nwu,
    quad_velocity_nwu,
    rotation_nwu_flu,
)

FLIP = P_FLIP


@dataclass(frozen=True)
class SensorSpec:
    """One simulated sensor: rate (Hz), latency (s), noise std per component."""

    name: str
    rate_hz: float
    latency_s: float
    std: tuple[float, ...]


DEFAULT_SENSORS = (
    SensorSpec("position", 50.0, 0.02, (0.01,) * 3 + (0.03,) * 3),
    SensorSpec("attitude", 250.0, 0.004, (0.005,) * 3 + (0.02,) * 3),
    SensorSpec("cable", 100.0, 0.01, (0.004, 0.004)),
    SensorSpec("imu", 50.0, 0.004, (0.3,) * 3),
)


def encoder_angles(x: np.ndarray) -> np.ndarray:
    """(angle_x, angle_y) of the cable in the body FRD frame, as the encoder reads them."""
    R = rotation_nwu_flu(x[PHI], x[THETA], x[PSI])
    d_frd = FLIP * (R.T @ -cable_direction(x[ALPHA], x[BETA]))
    return np.array([math.atan2(-d_frd[1], d_frd[2]), math.asin(d_frd[0])])


def specific_force_flu(x: np.ndarray, qdd: np.ndarray, L: float, g: float) -> np.ndarray:
    """Accelerometer reading (FLU) of the quad: R^T (a_Q + g e3)."""
    # q'' holds the accelerations of the coordinates (xP, yP, zP, alpha, beta, ...), in order.
    a_q = np.array(qdd[:3]) + L * cable_direction_accel(
        x[ALPHA], x[BETA], x[DALPHA], x[DBETA], qdd[3], qdd[4]
    )
    a_q[2] += g
    return rotation_nwu_flu(x[PHI], x[THETA], x[PSI]).T @ a_q


def truth_values(name: str, x: np.ndarray, qdd: np.ndarray, L: float, g: float) -> np.ndarray:
    """The noiseless reading of sensor ``name`` (paper frame) at state x."""
    if name == "position":
        return np.concatenate([quad_position_nwu(x, L), quad_velocity_nwu(x, L)])
    if name == "attitude":
        roll, pitch, yaw = euler_ned(x)
        return np.concatenate([[roll, -pitch, -yaw], FLIP * body_rates_frd(x)])
    if name == "cable":
        return encoder_angles(x)
    if name == "imu":
        return specific_force_flu(x, qdd, L, g)
    raise ValueError(name)


KINDS = {
    "position": (QUAD_POS, QUAD_VEL),
    "attitude": (ATTITUDE, BODY_RATES),
    "cable": (CABLE,),
    "imu": (ACCEL,),
}


@dataclass
class Flight:
    """A recorded truth flight: states at 1 kHz and readings with arrival times."""

    plant: Plant
    t_s: np.ndarray
    x: np.ndarray
    omega: np.ndarray
    commands: list[tuple[float, np.ndarray]]
    esc: list[tuple[float, float, np.ndarray]]  # (arrival, sample, omega)
    readings: list[tuple[float, Reading]] = field(default_factory=list)  # (arrival, reading)

    def truth_at(self, t: float) -> np.ndarray:
        i = int(round(t * 1000.0))
        return self.x[min(max(i, 0), len(self.x) - 1)]


def fly(
    duration_s: float = 6.0,
    seed: int = 1,
    sensors: tuple[SensorSpec, ...] = DEFAULT_SENSORS,
    motor_lag_s: float = 0.02,
    step_at_s: float = 1.5,
    step_m: tuple[float, float, float] = (0.6, -0.4, 0.3),
    cable_counts_per_rev: int = 4096,
    wind_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
    esc_rate_hz: float = 50.0,
    esc_latency_s: float = 0.005,
    mass_scale: float = 1.0,
    cable_scale: float = 1.0,
    quad_drag_n_s_m: float = drag.DEFAULT_N_S_M,
) -> Flight:
    """Fly the hover controller through a setpoint step; record truth and readings.

    ``mass_scale`` and ``cable_scale`` scale the payload mass and cable length the physics
    flies; the flight's ``plant`` (what the estimator and controller are told) keeps the
    airframe's. The quad meets the still air's linear drag ``quad_drag_n_s_m`` (the vehicle's
    nominal SIM_DRAG_QUAD by default).
    """
    rng = np.random.default_rng(seed)
    plant = Plant.from_airframe(Airframe.paper())
    true_plant = _scaled(plant, mass_scale, cable_scale)
    af = true_plant.airframe
    L, g = af.cable_length_m, af.gravity_m_s2
    h = hover(true_plant, (0.0, 0.0, 1.0))
    integ = Integrator(true_plant, h.x0, dt_s=1e-3, motor_lag_s=motor_lag_s, omega=h.u0,
                       ext_force_n=np.array([*wind_n, 0.0, 0.0, 0.0, quad_drag_n_s_m]))  # fmt: skip
    ctrl = HoldController(design_hold_gain(plant), af.omega_max_rad_s,
                          h.x0[list(PAYLOAD_POSITION)], 0.0)  # fmt: skip
    n = int(round(duration_s * 1000))
    xs = np.empty((n + 1, 16))
    om = np.empty((n + 1, 4))
    xs[0], om[0] = integ.x, integ.omega
    commands: list[tuple[float, np.ndarray]] = []
    cmd = h.u0.copy()
    periods = {s.name: max(1, int(round(1000.0 / s.rate_hz))) for s in sensors}
    esc_period = max(1, int(round(1000.0 / esc_rate_hz)))
    readings: list[tuple[float, Reading]] = []
    esc: list[tuple[float, float, np.ndarray]] = []
    for i in range(n + 1):
        t = i * 1e-3
        x = integ.x.copy()
        if i % 4 == 0:
            if abs(t - step_at_s) < 5e-4:
                ctrl.setpoint = ctrl.setpoint + np.array(step_m)
            cmd = ctrl.command(x, 0.004)
            commands.append((t, cmd.copy()))
        qdd = None
        for s in sensors:
            if i % periods[s.name]:
                continue
            if qdd is None:
                qdd = accelerations(true_plant, x, integ.omega, np.array(wind_n),
                                    quad_drag_n_s_m=quad_drag_n_s_m)  # fmt: skip
            z = truth_values(s.name, x, qdd, L, g) + rng.normal(0.0, s.std)
            if s.name == "cable":
                q = 2 * math.pi / cable_counts_per_rev
                z = np.round(truth_values(s.name, x, qdd, L, g) / q) * q + rng.normal(0.0, s.std)
            readings.append((t + s.latency_s, Reading(s.name, t, KINDS[s.name], z,
                                                      np.array(s.std))))  # fmt: skip
        if i % esc_period == 0:
            esc.append((t + esc_latency_s, t, integ.omega.copy()))
        if i == n:
            break
        integ.step(cmd)
        xs[i + 1], om[i + 1] = integ.x, integ.omega
    readings.sort(key=lambda e: e[0])
    esc.sort(key=lambda e: e[0])
    return Flight(plant, np.arange(n + 1) * 1e-3, xs, om, commands, esc, readings)


def _scaled(plant: Plant, mass_scale: float, cable_scale: float) -> Plant:
    if mass_scale == 1.0 and cable_scale == 1.0:
        return plant
    af = plant.airframe
    return Plant.from_airframe(dataclasses.replace(
        af, payload_mass_kg=af.payload_mass_kg * mass_scale,
        cable_length_m=af.cable_length_m * cable_scale))  # fmt: skip


@dataclass
class Replay:
    """The estimator's outputs at every control tick, beside the truth."""

    t_s: np.ndarray
    x_hat: np.ndarray
    P: np.ndarray
    x_true: np.ndarray


def replay(flight: Flight, estimator, start_s: float = 0.0, use_esc: bool = True,
           tamper=None) -> Replay:  # fmt: skip
    """Feed the flight to ``estimator`` as the bridge would, at 250 Hz ticks.

    ``tamper(reading) -> reading | None`` may alter or drop each reading before it is added.
    The estimate is asked for at each tick's instant (where the command applies).
    """
    ri = ei = 0
    ts, xh, Ps, xt = [], [], [], []
    cmd_i = 0
    for tick in range(int(round(flight.t_s[-1] / 0.004)) + 1):
        now = tick * 0.004
        while ri < len(flight.readings) and flight.readings[ri][0] <= now + 1e-9:
            r = flight.readings[ri][1]
            ri += 1
            if tamper is not None:
                r = tamper(r)
                if r is None:
                    continue
            estimator.add(r)
        while use_esc and ei < len(flight.esc) and flight.esc[ei][0] <= now + 1e-9:
            estimator.rotor_speeds_measured(flight.esc[ei][1], flight.esc[ei][2])
            ei += 1
        while cmd_i < len(flight.commands) and flight.commands[cmd_i][0] <= now + 1e-9:
            estimator.command(*flight.commands[cmd_i])
            cmd_i += 1
        estimator.advance(now)
        if now >= start_s and estimator.initialized:
            est = estimator.estimate(now)
            ts.append(now)
            xh.append(est.x)
            Ps.append(est.P)
            xt.append(flight.truth_at(now))
    return Replay(np.array(ts), np.array(xh), np.array(Ps), np.array(xt))


@dataclass
class ClosedLoop:
    """A flight of the tracking law on the estimate (or the truth), in process."""

    t_s: np.ndarray
    x_true: np.ndarray
    x_law: np.ndarray
    handback: str | None


def closed_loop(
    law,
    reference,
    duration_s: float,
    estimator=None,
    seed: int = 1,
    sensors: tuple[SensorSpec, ...] = DEFAULT_SENSORS,
    motor_lag_s: float = 0.02,
    engage_after_s: float = 1.5,
    cable_counts_per_rev: int = 4096,
    tamper=None,
    quad_drag_n_s_m: float = drag.DEFAULT_N_S_M,
) -> ClosedLoop:
    """Hover under the vehicle's controller for ``engage_after_s`` (the estimator converging,
    as in the bridge's pre-stream), then fly ``reference`` with ``law`` on the estimate
    (``estimator`` given) or on the truth. ESC speeds at 50 Hz, 5 ms late.
    ``tamper(reading) -> reading | None`` may alter or drop each reading before the
    estimator gets it."""
    rng = np.random.default_rng(seed)
    plant = Plant.from_airframe(Airframe.paper())
    af = plant.airframe
    L, g = af.cable_length_m, af.gravity_m_s2
    start = reference.sample(0.0).x_d
    h = hover(plant, tuple(start[list(PAYLOAD_POSITION)]))
    integ = Integrator(plant, h.x0, dt_s=1e-3, motor_lag_s=motor_lag_s, omega=h.u0,
                       ext_force_n=np.array([0.0] * 6 + [quad_drag_n_s_m]))  # fmt: skip
    hold = HoldController(design_hold_gain(plant), af.omega_max_rad_s,
                          h.x0[list(PAYLOAD_POSITION)], 0.0)  # fmt: skip
    periods = {s.name: max(1, int(round(1000.0 / s.rate_hz))) for s in sensors}
    queue: list[tuple[float, Reading]] = []
    esc_queue: list[tuple[float, float, np.ndarray]] = []
    n = int(round((engage_after_s + duration_s) * 1000))
    ts, xt, xl = [], [], []
    cmd = h.u0.copy()
    engaged = False
    handback = None
    for i in range(n + 1):
        t = i * 1e-3
        x = integ.x.copy()
        qdd = None
        for s in sensors:
            if i % periods[s.name]:
                continue
            if qdd is None:
                qdd = accelerations(plant, x, integ.omega, quad_drag_n_s_m=quad_drag_n_s_m)
            z = truth_values(s.name, x, qdd, L, g)
            if s.name == "cable":
                q = 2 * math.pi / cable_counts_per_rev
                z = np.round(z / q) * q
            z = z + rng.normal(0.0, s.std)
            queue.append((t + s.latency_s, Reading(s.name, t, KINDS[s.name], z,
                                                   np.array(s.std))))  # fmt: skip
        if i % 20 == 0:
            esc_queue.append((t + 0.005, t, integ.omega.copy()))
        if i % 4 == 0:
            if estimator is not None:
                for e in [e for e in queue if e[0] <= t + 1e-9]:
                    r = e[1] if tamper is None else tamper(e[1])
                    if r is not None:
                        estimator.add(r)
                queue = [e for e in queue if e[0] > t + 1e-9]
                for e in [e for e in esc_queue if e[0] <= t + 1e-9]:
                    estimator.rotor_speeds_measured(e[1], e[2])
                esc_queue = [e for e in esc_queue if e[0] > t + 1e-9]
                estimator.advance(t)
            x_law = x
            if estimator is not None and estimator.initialized:
                x_law = estimator.estimate(t, with_covariance=False).x
            if t < engage_after_s - 1e-9:
                cmd = hold.command(x, 0.004)
            else:
                t_m = t - engage_after_s
                if estimator is not None and handback is None:
                    handback = estimator.health()
                if handback is not None:
                    break
                if not engaged:
                    law.engage(0.0, x_law, reference.sample(0.0), integ.omega.copy())
                    engaged = True
                cmd = law.update(t_m, x_law, reference.sample(t_m))
                ts.append(t_m)
                xt.append(x)
                xl.append(x_law)
            if estimator is not None:
                estimator.command(t, cmd)
        if i == n:
            break
        integ.step(cmd)
    return ClosedLoop(np.array(ts), np.array(xt), np.array(xl), handback)
