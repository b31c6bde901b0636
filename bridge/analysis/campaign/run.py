"""One campaign run: a pure function of (setup, run id, seed, parameters) -> a table row.

The controller (gain and law limits) is made on the nominal airframe; the run flies the
true airframe the parameters describe, through the project's closed-loop simulator
(:func:`bridge.closed_loop.simulate`, hybrid cable) with the rotor lag and loop delay
they give, from the mission's start state displaced by the initial swing and position
offset. The law reads either the estimate (the vehicle's sensor models and the bridge's
estimator in the loop, :mod:`quadpayload.bridge.analysis.sensed_loop`) or the true state.
Nothing here reads a file, a clock or a global: the same inputs give the same row
in any process, on any scheduler.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from quadpayload.bridge.analysis import sensed_loop as sl
from quadpayload.bridge.analysis.campaign.space import CampaignError
from quadpayload.bridge.analysis.closed_loop import (
    Envelope,
    SimConfig,
    Trajectory,
    simulate_compiled,
)
from quadpayload.bridge.analysis.metrics import cable_angle, settling_time, step_progress
from quadpayload.bridge.control.flight_designs import make_flight_law
from quadpayload.bridge.control.law import LawConfig, LawError
from quadpayload.bridge.estimation import EstimatorError
from quadpayload.bridge.flight.config import FlightConfig
from quadpayload.firmware_params import Airframe, ModelError, QuadPayloadError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant import state as st
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.sensing.realism import Realism

#: Outcome columns of a row, in table order (units in the names).
OUTCOMES: tuple[str, ...] = (
    "settling_time_s",
    "overshoot",
    "peak_swing_rad",
    "peak_tilt_rad",
    "final_error_m",
    "rms_error_m",
    "control_effort_rad2_s",
    "longest_saturation_s",
    "slack_events",
)

#: Failure reasons (the ``failure`` column; empty for a success).
FAILURES: dict[str, str] = {
    "plant": "the plant reached a singular or non-finite state",
    "tilt": "the quad tilted beyond the safety limit",
    "error": "the payload left the safety envelope around the reference",
    "saturation": "a rotor stayed saturated longer than allowed",
    "not_settled": "the payload was not within the tolerance over the final window",
    "estimator": "the estimator declared its estimate unfit to fly on (the flight hands back)",
}


#: The bridge's flight defaults: the campaign's safety envelope is the one a flight has.
_FLIGHT = FlightConfig()


@dataclass(frozen=True)
class Criteria:
    """What counts as a successful run.

    Attributes
    ----------
    tolerance_m
        The payload must stay within this of the reference over the final window, m.
    settle_window_s
        Length of that final window, s.
    max_tilt_rad
        Safety limit on the quad's tilt (as the bridge's envelope, ``fly --max-tilt``), rad.
    max_error_m
        Safety limit on the payload's distance from the reference (bridge envelope), m.
    max_saturation_s
        Longest allowed stretch with a rotor command clipped, s.
    """

    tolerance_m: float = 0.05
    settle_window_s: float = 2.0
    max_tilt_rad: float = _FLIGHT.max_tilt_rad
    max_error_m: float = _FLIGHT.max_error_m
    max_saturation_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("tolerance_m", "settle_window_s", "max_tilt_rad", "max_error_m"):
            check_positive(name, getattr(self, name), CampaignError)
        check_positive("max_saturation_s", self.max_saturation_s, CampaignError, allow_zero=True)


@dataclass(frozen=True)
class Setup:
    """Everything a run needs besides its parameters and seed (picklable, immutable).

    Attributes
    ----------
    airframe
        The nominal airframe (what the controller was designed on).
    gains
        The design (a :class:`~quadpayload.bridge.control.gains_file.DesignResult`, made on
        ``airframe``); :func:`make_law` turns it into the law a run flies.
    mission
        :class:`bridge.runner.MissionSpec`-like object with ``build(plant, start_m)``.
    sim
        Rates and duration of the closed loop (lag and delay are per run).
    criteria
        Success criteria.
    prefilter
        Run the law behind the set-point prefilter, as ``fly`` does by default
        (:mod:`quadpayload.bridge.control.prefilter`); off: the paper's set-point jump.
    state_source
        What the law reads: ``estimate`` (the vehicle's sensor models and the bridge's
        estimator, :class:`~quadpayload.bridge.analysis.sensed_loop.SensedState`; what a
        campaign's :class:`~.session.Definition` defaults to) or ``truth`` (the plant's state,
        the compiled loop; this object's default, the faster path).
    """

    airframe: Airframe
    gains: Any = field(repr=False)
    mission: Any
    sim: SimConfig
    criteria: Criteria = field(default_factory=Criteria)
    prefilter: bool = False
    state_source: str = "truth"


def make_law(setup: Setup, config: LawConfig) -> Any:
    """The law a flight runs the setup's gains with (:func:`make_flight_law`: the paper's
    ``TrackingLaw`` for 4 x 19 gains, ``AugmentedLaw`` with its rotor observer for an
    augmented design, behind the prefilter if asked)."""
    return make_flight_law(setup.gains, config, setup.airframe, prefilter=setup.prefilter)


def true_airframe(nominal: Airframe, params: dict[str, float]) -> Airframe:
    """The airframe a run flies: ``nominal`` with the run's physical parameters applied."""
    inertia = params.get("inertia_error", 0.0)
    ct = params.get("thrust_coef_error", 0.0)
    km = params.get("moment_coef_error", 0.0)
    rotors = tuple(
        replace(
            r,
            thrust_coef_n=r.thrust_coef_n * (1.0 + ct),
            moment_ratio_m=r.moment_ratio_m * (1.0 + km),
        )
        for r in nominal.rotors
    )
    return replace(
        nominal,
        payload_mass_kg=params.get("payload_mass_kg", nominal.payload_mass_kg),
        cable_length_m=params.get("cable_length_m", nominal.cable_length_m),
        inertia_kg_m2=tuple(i * (1.0 + inertia) for i in nominal.inertia_kg_m2),
        rotors=rotors,
    )


def initial_state(x_start: np.ndarray, params: dict[str, float], seed: int) -> np.ndarray:
    """The mission's start state displaced by the run's initial swing and position offset,
    in directions drawn from the run's seed (uniform on the sphere / circle)."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    x0 = np.array(x_start, dtype=float)
    x0[list(st.PAYLOAD_POSITION)] += params.get("position_offset_m", 0.0) * direction
    swing = params.get("initial_swing_rad", 0.0)
    # alpha = pi/2, beta = 0 hangs straight down; small (d_alpha, d_beta) tilt the cable by
    # about their norm, so this puts the cable ``swing`` from the vertical.
    x0[st.ALPHA] += swing * math.cos(azimuth)
    x0[st.BETA] += swing * math.sin(azimuth)
    return x0


def wind(params: dict[str, float], seed: int) -> dict[str, Any]:
    """The closed loop's wind settings of a run: the mean wind's speed in a horizontal
    direction drawn from the run's seed (its own stream: the start's draws do not change),
    the gust intensity, the payload's drag area; calm (no drag) when there is no wind."""
    speed = params.get("wind_mean_m_s", 0.0)
    w20 = params.get("gust_intensity_m_s", 0.0)
    if speed == 0.0 and w20 == 0.0:
        return {}
    azimuth = np.random.default_rng([int(seed), 2]).uniform(0.0, 2.0 * math.pi)
    mean = (speed * math.cos(azimuth), speed * math.sin(azimuth), 0.0)
    return {"wind_mean_m_s": mean, "wind_w20_m_s": w20,
            "payload_drag_m2": params.get("payload_drag_m2", 0.0)}  # fmt: skip


def simulate_run(
    setup: Setup, seed: int, params: dict[str, float]
) -> tuple[Trajectory, Any, np.ndarray]:
    """Fly one run: (trajectory, reference, x0). Raises ModelError if the plant breaks."""
    af = setup.airframe
    nominal_plant = Plant.from_airframe(af)
    reference, duration = setup.mission.build(nominal_plant, np.zeros(3))
    x0 = initial_state(reference.initial_state, params, seed)
    sim = replace(
        setup.sim,
        duration_s=duration,
        motor_lag_s=params.get("motor_tau_s", 0.0),
        loop_delay_s=params.get("loop_delay_s", 0.0),
        seed=seed,
        hybrid_cable=True,
        **wind(params, seed),
    )
    true_plant = Plant.from_airframe(true_airframe(af, params))
    law = make_law(setup, LawConfig(af.omega_max_rad_s))
    envelope = Envelope(setup.criteria.max_tilt_rad, setup.criteria.max_error_m)
    if setup.state_source == "truth":
        traj = simulate_compiled(true_plant, law, reference, sim, x0=x0, envelope=envelope)
    else:
        realism, assumed_lag_s = sensors(params)
        traj = sl.simulate_on_estimate(nominal_plant, true_plant, law, reference, sim, realism,
                                       seed, x0=x0, envelope=envelope,
                                       motor_lag_s=assumed_lag_s)  # fmt: skip
    return traj, reference, x0


def sensors(params: dict[str, float]) -> tuple[Realism, float]:
    """The sensors of a run and the rotor lag its estimator assumes, s: the vehicle's nominal
    models with the run's noise scale and latency (seeded from the run's seed by the loop);
    the lag is the nominal ``SIM_MOT_TAU`` (the bridge does not know the true one)."""
    base = sl.nominal_realism()
    realism = sl.scaled_realism(
        base, params.get("sensor_noise_scale", 1.0), params.get("sensor_latency_s")
    )
    return realism, base.motor_tau_s


def _longest_true_run_s(flags: np.ndarray, dt: float) -> float:
    if not flags.any():
        return 0.0
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return float(np.max(edges[1::2] - edges[0::2])) * dt


def outcomes(traj: Trajectory, reference: Any, criteria: Criteria) -> dict[str, Any]:
    """success, failure reason and the figures of :data:`OUTCOMES` of one trajectory."""
    t = traj.t_s
    pos, ref = traj.position_m, traj.desired_position_m
    err = np.linalg.norm(pos - ref, axis=1)
    dt = float(t[1] - t[0])
    tilt = np.arccos(np.clip(np.cos(traj.x[:, st.PHI]) * np.cos(traj.x[:, st.THETA]), -1.0, 1.0))
    sat = np.asarray(traj.saturated, dtype=bool).any(axis=1)
    start, target = getattr(reference, "start_m", None), getattr(reference, "target_m", None)
    if start is not None and target is not None and np.any(np.asarray(start) != target):
        overshoot = max(
            0.0, float(np.max(step_progress(pos, np.asarray(start), np.asarray(target)))) - 1.0
        )
    else:
        overshoot = math.nan
    out: dict[str, Any] = {
        "settling_time_s": settling_time(t, err, criteria.tolerance_m),
        "overshoot": overshoot,
        "peak_swing_rad": float(np.max(cable_angle(traj.x))),
        "peak_tilt_rad": float(np.max(tilt)),
        "final_error_m": float(err[-1]),
        "rms_error_m": math.sqrt(float(np.trapezoid(err**2, t)) / float(t[-1] - t[0])),
        "control_effort_rad2_s": float(np.trapezoid(np.sum(np.square(traj.du), axis=1), t)),
        "longest_saturation_s": _longest_true_run_s(sat, dt),
        "slack_events": sum(1 for e in traj.events if "slack" in e.kind.split("+")),
    }
    window = t >= t[-1] - criteria.settle_window_s
    if traj.stopped:
        failure = traj.stopped
    elif out["longest_saturation_s"] > criteria.max_saturation_s:
        failure = "saturation"
    elif float(np.max(err[window])) > criteria.tolerance_m:
        failure = "not_settled"
    else:
        failure = ""
    return {"success": not failure, "failure": failure, **out}


def fly_traced(
    setup: Setup, run_id: int, seed: int, params: dict[str, float]
) -> tuple[dict[str, Any], Trajectory | None]:
    """The table row of one run (run_id, seed, the parameters, success, failure, outcomes)
    and its trajectory (None when the plant broke down)."""
    row: dict[str, Any] = {"run_id": int(run_id), "seed": int(seed)}
    row.update({k: float(v) for k, v in params.items()})
    try:
        traj, reference, _ = simulate_run(setup, seed, params)
    except (ModelError, LawError):  # diverged: the state left the model's domain
        row.update({"success": False, "failure": "plant"})
        row.update({k: math.nan for k in OUTCOMES})
        return row, None
    except EstimatorError:  # the estimate itself broke down
        row.update({"success": False, "failure": "estimator"})
        row.update({k: math.nan for k in OUTCOMES})
        return row, None
    except QuadPayloadError as exc:  # a run the setup cannot fly at all: say which
        raise CampaignError(f"run {run_id}: {exc}") from None
    row.update(outcomes(traj, reference, setup.criteria))
    return row, traj


def fly(setup: Setup, run_id: int, seed: int, params: dict[str, float]) -> dict[str, Any]:
    """The table row of one run (see :func:`fly_traced`)."""
    return fly_traced(setup, run_id, seed, params)[0]


def fly_task(setup: Setup, task: tuple[int, int, dict[str, float]]) -> dict[str, Any]:
    """:func:`fly` on a plan entry (run_id, seed, params): what schedulers map."""
    run_id, seed, params = task
    return fly(setup, run_id, seed, params)
